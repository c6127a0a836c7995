"""Experiment trackers: a run's metrics, config and pictures also sent to Weights & Biases or MLflow.

``mtasp train --track wandb|mlflow`` sets ``tracking.backend``; the trainer then opens a
:class:`Tracker` (:func:`open_tracker`) beside its CSV tables: the config at the start, each
metrics and evaluation row as it is written (``TABLE/KEY``, stepped by ``episode``), the run plot
and the goal pictures at the end. The run folder stays the record: a tracker that fails mid-run
is logged and dropped, and training goes on.

* W&B runs offline (files under ``RUN_DIR/wandb/``, ``wandb sync`` uploads them) unless this
  machine is logged in, or ``tracking.wandb_mode`` says otherwise.
* MLflow writes to a local SQLite store beside the run folder by default (``mlflow.db``,
  artifacts in ``mlartifacts/``): MLflow 3 refuses its old plain-folder store unless told to.

Both are optional extras; :func:`check_tracker` turns an unknown name or a missing extra into
one line with the fix, before any service starts.
"""

from __future__ import annotations

import difflib
import importlib.util
import json
import logging
import math
import netrc
import os
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Literal, Protocol

from mtasp.config.run import TrackingConfig
from mtasp.errors import UserError

log = logging.getLogger("mtasp.tracking")

# tracker name -> (the module it needs, the extra that installs it)
TRACKERS: dict[str, tuple[str, str]] = {"wandb": ("wandb", "wandb"), "mlflow": ("mlflow", "mlflow")}
RUN_ID_TAG = "mtasp.run_id"


class Tracker(Protocol):
    """Where a run's numbers and pictures go besides its folder."""

    def log_metrics(self, table: str, row: Mapping[str, Any]) -> None: ...

    def log_files(self, paths: Iterable[Path]) -> None: ...

    def close(self) -> None: ...


def check_tracker(name: str) -> str:
    """``name`` if it is a tracker whose package is installed; else a :class:`UserError` with the fix."""
    if name not in TRACKERS:
        close = difflib.get_close_matches(name, list(TRACKERS), n=1)
        hint = f"did you mean '{close[0]}'? " if close else ""
        raise UserError(f"unknown tracker '{name}'; {hint}trackers: {', '.join(TRACKERS)}")
    module, extra = TRACKERS[name]
    if importlib.util.find_spec(module) is None:
        raise UserError(
            f"--track {name} needs the {module} package, which is not installed: pip install 'mtasp[{extra}]'"
        )
    return name


def numeric_items(row: Mapping[str, Any]) -> dict[str, float]:
    """The finite numbers of a metrics row, without its ``episode`` index."""
    return {
        key: float(value)
        for key, value in row.items()
        if key != "episode"
        and isinstance(value, int | float)
        and not isinstance(value, bool)
        and math.isfinite(value)
    }


def flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """``{"td3": {"tau": 0.05}}`` -> ``{"td3.tau": "0.05"}`` (lists as JSON): MLflow's params."""
    flat: dict[str, str] = {}
    for key, value in data.items():
        path = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, Mapping):
            flat.update(flatten(value, path))
        else:
            flat[path] = value if isinstance(value, str) else json.dumps(value)
    return flat


# --------------------------------------------------------------------------- Weights & Biases


def logged_in_to_wandb() -> bool:
    """Whether W&B has a key here: ``WANDB_API_KEY``, or ``wandb login``'s entry in ~/.netrc."""
    if os.environ.get("WANDB_API_KEY"):
        return True
    host = os.environ.get("WANDB_BASE_URL", "https://api.wandb.ai").split("://")[-1].split("/")[0]
    try:
        return netrc.netrc().authenticators(host) is not None
    except (OSError, netrc.NetrcParseError):
        return False


def wandb_mode(setting: str) -> Literal["online", "offline"]:
    """The mode to run W&B in: the setting, or for "auto" online only when logged in."""
    if setting in ("online", "offline"):
        return "online" if setting == "online" else "offline"
    return "online" if logged_in_to_wandb() else "offline"


class WandbTracker:
    """One W&B run (its id is the MT-ASP run id, so a resumed run continues it)."""

    def __init__(
        self, settings: TrackingConfig, run_dir: Path, run_id: str, config: Mapping[str, Any]
    ) -> None:
        import wandb

        self._wandb = wandb
        self.mode = wandb_mode(settings.wandb_mode)
        self.run = wandb.init(
            project=settings.project,
            dir=str(run_dir),
            id=run_id,
            name=run_dir.name,
            resume="allow",
            mode=self.mode,
            config=dict(config),
            settings=wandb.Settings(console="off"),
        )
        self.run.define_metric("episode")
        self.run.define_metric("*", step_metric="episode")  # rows of both tables, in episode order

    def log_metrics(self, table: str, row: Mapping[str, Any]) -> None:
        values = {f"{table}/{key}": value for key, value in numeric_items(row).items()}
        self.run.log({"episode": int(row["episode"]), **values})

    def log_files(self, paths: Iterable[Path]) -> None:
        self.run.log({f"figures/{path.stem}": self._wandb.Image(str(path)) for path in paths})

    def close(self) -> None:
        self.run.finish()
        # finish() can return before W&B's service has written the run file; its teardown waits
        # for that, so the run is on disk when close() returns (as at interpreter exit).
        self._wandb.teardown()


# --------------------------------------------------------------------------- MLflow


def default_mlflow_uri(run_dir: Path) -> str:
    return f"sqlite:///{run_dir.resolve().parent / 'mlflow.db'}"


class MlflowTracker:
    """One MLflow run, tagged with the MT-ASP run id (a resumed run continues it)."""

    def __init__(
        self, settings: TrackingConfig, run_dir: Path, run_id: str, config: Mapping[str, Any]
    ) -> None:
        from mlflow.entities import Param
        from mlflow.tracking import MlflowClient

        self.uri = settings.mlflow_uri or default_mlflow_uri(run_dir)
        self.client = MlflowClient(tracking_uri=self.uri)
        experiment = self.client.get_experiment_by_name(settings.project)
        if experiment is not None:
            experiment_id = experiment.experiment_id
        else:
            artifacts = (
                (run_dir.resolve().parent / "mlartifacts").as_uri() if not settings.mlflow_uri else None
            )
            experiment_id = self.client.create_experiment(settings.project, artifact_location=artifacts)
        found = self.client.search_runs([experiment_id], f"tags.`{RUN_ID_TAG}` = '{run_id}'", max_results=1)
        if found:
            self.run_id = found[0].info.run_id
        else:
            run = self.client.create_run(experiment_id, run_name=run_dir.name, tags={RUN_ID_TAG: run_id})
            self.run_id = run.info.run_id
            params = [Param(key, value) for key, value in flatten(config).items()]
            for start in range(0, len(params), 100):  # MLflow takes at most 100 params a batch
                self.client.log_batch(self.run_id, params=params[start : start + 100])

    def log_metrics(self, table: str, row: Mapping[str, Any]) -> None:
        from mlflow.entities import Metric

        now, step = int(time.time() * 1000), int(row["episode"])
        metrics = [Metric(f"{table}/{key}", value, now, step) for key, value in numeric_items(row).items()]
        self.client.log_batch(self.run_id, metrics=metrics)

    def log_files(self, paths: Iterable[Path]) -> None:
        for path in paths:
            self.client.log_artifact(self.run_id, str(path), "figures")

    def close(self) -> None:
        self.client.set_terminated(self.run_id, "FINISHED")


# --------------------------------------------------------------------------- opening, guarding


class GuardedTracker:
    """A tracker whose failures are logged once and then ignored: the run folder is the record."""

    def __init__(self, name: str, tracker: Tracker) -> None:
        self.name = name
        self.tracker: Tracker | None = tracker

    def _call(self, method: str, *args: Any) -> None:
        if self.tracker is None:
            return
        try:
            getattr(self.tracker, method)(*args)
        except Exception as error:  # noqa: BLE001 - a tracker is optional: whatever it raises, training goes on
            log.error(
                "the %s tracker failed (%s: %s); the run goes on without it",
                self.name,
                type(error).__name__,
                error,
            )
            self.tracker = None

    def log_metrics(self, table: str, row: Mapping[str, Any]) -> None:
        self._call("log_metrics", table, row)

    def log_files(self, paths: Iterable[Path]) -> None:
        self._call("log_files", list(paths))

    def close(self) -> None:
        self._call("close")
        self.tracker = None


def open_tracker(
    settings: TrackingConfig, run_dir: str | Path, run_id: str, config: Mapping[str, Any]
) -> GuardedTracker | None:
    """The run's tracker (None for ``backend="none"``); raises :class:`UserError` if it cannot start."""
    if settings.backend == "none":
        return None
    check_tracker(settings.backend)
    kind = WandbTracker if settings.backend == "wandb" else MlflowTracker
    tracker = kind(settings, Path(run_dir), run_id, config)
    log.info("tracking the run with %s", settings.backend)
    return GuardedTracker(settings.backend, tracker)
