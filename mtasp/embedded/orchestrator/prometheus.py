"""Prometheus metrics, named as the official orchestrator names them."""

from __future__ import annotations

from typing import TYPE_CHECKING

from prometheus_client import CollectorRegistry, Counter, Gauge, Summary, start_http_server

if TYPE_CHECKING:
    from mtasp.embedded.orchestrator.trial import Trial


class PrometheusMetrics:
    """The orchestrator's metrics, in their own registry (served only with --prometheus_port)."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.trial_duration = Summary("orchestrator_trial_duration_seconds",
                                      "Duration (in seconds) of a trial", registry=self.registry)
        self.tick_duration = Summary("orchestrator_tick_duration_seconds",
                                     "Duration (in seconds) of a normal step (not the first or last step)",
                                     registry=self.registry)
        self.gc_duration = Summary("orchestrator_garbage_collection_duration_seconds",
                                   "Duration (in seconds) of a trial garbage collection call",
                                   registry=self.registry)
        self.trials_started = Counter("orchestrator_trials_started", "Trials started", registry=self.registry)
        self.trials_ended = Counter("orchestrator_trials_ended", "Trials ended", registry=self.registry)
        self.trials_known = Gauge("orchestrator_trials_known", "Trials held (until garbage collection)",
                                  registry=self.registry)

    def trial_ended(self, trial: Trial) -> None:
        self.trials_ended.inc()
        self.trial_duration.observe((trial.end_ns - trial.start_ns) / 1e9)

    def serve(self, port: int, host: str) -> None:
        """Serve ``/metrics`` over HTTP on ``host:port`` (a daemon thread)."""
        start_http_server(port, addr=host, registry=self.registry)
