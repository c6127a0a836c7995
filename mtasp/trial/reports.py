"""The trainer's trial reports: which trials were lost, which evaluation rounds are in.

The launcher sees a trial end (``WatchTrials``) but not why: a trial that the orchestrator
hard-ended because its environment or an actor went away (the documented end reasons:
``Environment [env] stream failure [...]``, ``Action processing requirement failure
[Required actors [...] unavailable ...]``, ``Failed to initialize ...``, docs/cogment-protocol-notes.md)
looks like any other. The trainer knows: its datalog session ends without an outcome, with
the orchestrator's ``Forced termination: REASON`` event on the last sample.

So the trainer publishes a :class:`TrialReport` as a version of the registry model
``RUN_ID.trials`` each time it loses a trial or completes an evaluation round, and the
launcher follows that model (:class:`ReportFollower`) to retry lost trials and to know when
the final evaluation is in. Each report is cumulative (every lost trial of this trainer
session so far), so a follower that only sees the latest version misses nothing.
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

import cogment
import grpc

from mtasp.sdk.model_sync import model_id

log = logging.getLogger("mtasp.trial.reports")
REPORTS_AGENT = "trials"
PROPERTY = "report"
TERMINATION_EVENT = "Forced termination"


def reports_model(run_id: str) -> str:
    """The registry model carrying run ``run_id``'s trial reports."""
    return model_id(run_id, REPORTS_AGENT)


@dataclass(frozen=True)
class LostTrial:
    """A trial that ended without an outcome, and the orchestrator's reason."""

    trial_id: str
    mode: str
    episode: int
    index: int
    reason: str


@dataclass
class TrialReport:
    """Everything the trainer has to say about trials, so far (this trainer session)."""

    lost: list[LostTrial] = field(default_factory=list)
    evaluated: list[str] = field(default_factory=list)  # "EPISODES/AGENT" of each finished round

    def to_properties(self) -> dict[str, str]:
        body = {"lost": [vars(trial) for trial in self.lost], "evaluated": self.evaluated}
        return {PROPERTY: json.dumps(body, separators=(",", ":"))}

    @classmethod
    def from_properties(cls, properties: dict[str, str]) -> TrialReport:
        body = json.loads(properties.get(PROPERTY, "{}"))
        return cls([LostTrial(**trial) for trial in body.get("lost", [])], list(body.get("evaluated", [])))


def evaluation_key(episodes_trained: int, agent: str) -> str:
    return f"{episodes_trained}/{agent}"


def termination_reason(events: Any) -> str | None:
    """The orchestrator's hard-end reason among a sample's special events, if any."""
    for event in events or ():
        if event.startswith(TERMINATION_EVENT):
            return event.split(":", 1)[1].strip() if ":" in event else event
    return None


async def publish_report(registry: Any, run_id: str, report: TrialReport) -> None:
    """One version of ``RUN_ID.trials`` carrying ``report`` (in memory only: never archived)."""
    await registry.publish_model(reports_model(run_id), b"{}", report.to_properties())


class ReportFollower:
    """The launcher side: the latest report, and waits on what it says (bounded)."""

    def __init__(self, registry: Any, run_id: str) -> None:
        self.registry = registry
        self.model = reports_model(run_id)
        self.latest = TrialReport()
        self._changed = asyncio.Condition()
        self._task: asyncio.Task | None = None

    def start(self) -> None:
        self._task = asyncio.create_task(self._follow())

    async def _follow(self) -> None:
        try:
            async for info in self.registry.iteration_updates(self.model):
                report = TrialReport.from_properties(dict(info.properties))
                async with self._changed:
                    self.latest = report
                    self._changed.notify_all()
        except (grpc.aio.AioRpcError, cogment.CogmentError, ValueError) as error:
            log.warning("stopped following %s: %s", self.model, error)

    async def wait(self, predicate: Callable[[TrialReport], Any]) -> Any:
        """The first truthy ``predicate(report)`` (no timeout: race it with one)."""
        async with self._changed:
            while True:
                value = predicate(self.latest)
                if value:
                    return value
                await self._changed.wait()

    def lost_among(self, trial_ids: set[str]) -> Awaitable[list[LostTrial]]:
        """Wait until one of ``trial_ids`` is reported lost; those lost."""
        return self.wait(lambda report: [t for t in report.lost if t.trial_id in trial_ids])

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
