"""The configuration of a distributed training run: the algorithm, the launcher, the services.

A :class:`RunConfig` is an :class:`~mtasp.config.algorithm.MTASPConfig` (task, seed, TD3,
networks, buffers, curriculum) plus two sections of its own:

* ``launcher``: how Algorithm 1 is run as Cogment trials (trials in flight, timeouts);
* ``services``: where the services are. An empty endpoint means "start it here" (the
  embedded default); a ``grpc://host:port`` endpoint means "use the one running there".

Presets live in ``mtasp/config/presets/NAME.yaml`` (one may ``extends:`` another);
:func:`load_run_config` applies a preset, then a YAML file, then ``--set a.b=c`` overrides, and
validates the result.
"""

from __future__ import annotations

import dataclasses
import difflib
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Literal

from mtasp.config.algorithm import BIG, MTASPConfig
from mtasp.config.base import ConfigBase, ConfigError, Range, apply_overrides, from_dict, read_file

PRESET_DIR = Path(__file__).resolve().parent / "presets"
_ENDPOINT = re.compile(r"^grpc://[^\s/:]+:(\d{1,5})$")
SERVICE_NAMES = ("orchestrator", "model_registry", "environment", "actors", "datalog")
DAY_S = 86_400.0  # the ceiling of every timeout: a longer one is a typo, and never fires


@dataclass(frozen=True)
class LauncherConfig(ConfigBase):
    """How the launcher runs Algorithm 1 as Cogment trials."""

    trials_in_flight: int = 4
    """P: trials running at once (training and evaluation alike)."""
    trial_timeout_s: float = 300.0
    """A trial still running after this long is terminated and the run stops with an error."""
    publish_timeout_s: float = 300.0
    """How long to wait, after an episode's last trial, for the trainer to publish its weights."""
    max_inactivity_s: int = 60
    """Cogment's ``max_inactivity``: the orchestrator ends a trial silent for this long."""
    connect_timeout_s: float = 10.0
    """How long the launcher waits for each service to answer before it gives up on the run."""
    trial_retries: int = 5
    """How many times a lost trial (hard-ended because a service went away) is started again
    before the run stops; 0: the first lost trial stops it (docs/crash-safety.md)."""
    retry_backoff_s: float = 1.0
    """The wait before the first retry of a trial; it doubles with each retry (at most 30 s)."""
    intern_join_timeout_s: float = 2.0
    """While a live intern holds a lease (``mtasp intern``), training trials carry an optional
    client slot for it; a trial waits at most this long for it to join (docs/interns.md)."""
    wait_for_intern_s: float = 0.0
    """Before its first training trial, the launcher waits up to this long for a live intern to
    attach (its lease), so an intern started beside the run (``docker compose --profile intern``)
    sees every episode; if none comes, the run goes on without one. 0: start at once."""

    RANGES: ClassVar[dict[str, Range]] = {
        "trials_in_flight": Range(1, 1024), "trial_timeout_s": Range(0, DAY_S, low_open=True),
        "publish_timeout_s": Range(0, DAY_S, low_open=True), "max_inactivity_s": Range(1, DAY_S),
        "connect_timeout_s": Range(0, DAY_S, low_open=True), "trial_retries": Range(0, 1000),
        "retry_backoff_s": Range(0, 3600), "intern_join_timeout_s": Range(0, 3600, low_open=True),
        "wait_for_intern_s": Range(0, DAY_S),
    }


@dataclass(frozen=True)
class ServicesConfig(ConfigBase):
    """Where the services are: an empty endpoint starts that service here, as a process."""

    orchestrator: str = ""
    """Lifecycle endpoint of a running Cogment orchestrator, ``grpc://host:port``."""
    model_registry: str = ""
    """Endpoint of a running Cogment model registry (v2 API)."""
    environment: str = ""
    """Endpoint of a running MT-ASP environment service (``python -m mtasp.app.environment``)."""
    actors: str = ""
    """Endpoint of a running MT-ASP actor service (``python -m mtasp.app.actors``)."""
    datalog: str = ""
    """Endpoint of a running MT-ASP trainer (``python -m mtasp.app.trainer``), the trials' datalog."""
    semantics: str = "embedded"
    """``embedded``: the embedded orchestrator started here adds our differences from the official one
    (``--mtasp_extensions=all``: stale trials swept every second, a lost environment hard-ends
    its trial, ...; docs/cogment-protocol-notes.md); ``official``: it behaves as the official one."""
    cogment: str = ""
    """The official ``cogment`` executable that runs the orchestrator, model registry and directory
    started here (``mtasp train --cogment``), in its official semantics; empty: the embedded ones."""
    discover: bool = False
    """Find the services through a Cogment directory, as the official stack does: every service
    started here registers in it, and the launcher, orchestrator, actors and trainer name each
    other ``cogment://discover``. Endpoints given above stay explicit."""
    directory: str = ""
    """With ``discover``: the endpoint of a running Cogment directory; empty: one is started here."""
    environment_workers: int = 2
    """Threads the environment service steps simulators on (trials keep moving meanwhile)."""
    actor_workers: int = 2
    """Threads the actor service runs policy inference on."""
    startup_timeout_s: float = 60.0
    """How long a service started here may take to accept connections."""
    stop_timeout_s: float = 60.0
    """How long a service may take to stop cleanly (the trainer writes its results) before it is killed."""
    restarts: int = 3
    """How many times ``mtasp train`` restarts a dead environment or actor service it started
    (same port; the launcher retries the trials it took down); 0: a dead service stops the run."""

    RANGES: ClassVar[dict[str, Range]] = {
        "environment_workers": Range(1, 1024), "actor_workers": Range(1, 1024),
        "startup_timeout_s": Range(0, DAY_S, low_open=True), "stop_timeout_s": Range(0, DAY_S, low_open=True),
        "restarts": Range(0, 1000),
    }

    def validate(self) -> None:
        for name in SERVICE_NAMES:
            url = getattr(self, name)
            if url and not valid_endpoint(url):
                self.fail(name, f"expected an endpoint like grpc://127.0.0.1:9000, got {url!r}")
        self._validate_cogment()

    def _validate_cogment(self) -> None:
        """The official-semantics and discovery settings."""
        if self.semantics not in ("embedded", "official"):
            self.fail("semantics", f"must be 'embedded' or 'official', got {self.semantics!r}")
        if self.directory and not valid_endpoint(self.directory):
            self.fail("directory", f"expected an endpoint like grpc://127.0.0.1:9005, got {self.directory!r}")
        if self.directory and not self.discover:
            self.fail("directory", "is only used with services.discover: true")


@dataclass(frozen=True)
class OfflineConfig(ConfigBase):
    """An offline run (``mtasp train --from-goals RUN``): recorded goals instead of teachers."""

    goals: str = ""
    """A goal dataset (``goals.jsonl``, or its archive ``goals.jsonl.gz``) whose recorded s0 and
    valid goals the training trials play again, in the recorded episode order, for a fresh student
    with no teachers; empty: teachers set the goals."""


@dataclass(frozen=True)
class CheckpointConfig(ConfigBase):
    """What the trainer saves to resume a killed run (``mtasp train --resume RUN``; docs/crash-safety.md)."""

    RENAMED_KEYS: ClassVar[dict[str, str]] = {"replay_last": "buffer_tail"}

    every: int = 1
    """Checkpoint after every this many episodes (and after the last one)."""
    buffer_tail: int = 100_000
    """The newest transitions of each replay buffer that a checkpoint keeps; a resume is exact
    (bit for bit the uninterrupted run) while no buffer holds more."""
    store_versions: bool = True
    """Store every published weights version in the registry's archive (``RUN/registry``), so a
    restarted registry still has them; off: they live in its memory only."""

    keep_last_versions: int = 0
    """Archive retention of the registry ``mtasp train`` starts: keep the last this many archived
    versions of each model (and those of ``keep_every_version``), remove the others; 0 keeps
    every version (the default; docs/crash-safety.md)."""
    keep_every_version: int = 0
    """With ``keep_last_versions``: also keep every this-many-th version (e.g. 10: v10, v20, ...)."""

    RANGES: ClassVar[dict[str, Range]] = {"every": Range(1, BIG), "buffer_tail": Range(0, BIG),
                                          "keep_last_versions": Range(0, BIG),
                                          "keep_every_version": Range(0, BIG)}


@dataclass(frozen=True)
class FiguresConfig(ConfigBase):
    """The goal pictures: TensorBoard images (``figures/*``) and PNG files in ``RUN_DIR/figures/``."""

    every: int = 1
    """Draw them after every this many evaluation rounds (and at the end); 0: never."""
    recent_goals: int = 200
    """How many of each teacher's newest valid goals the "teacher goals" picture shows."""

    RANGES: ClassVar[dict[str, Range]] = {"every": Range(0, BIG), "recent_goals": Range(1, 1_000_000)}


@dataclass(frozen=True)
class TrackingConfig(ConfigBase):
    """An experiment tracker the trainer also sends the run to (``mtasp train --track``; docs/tracking.md)."""

    backend: Literal["none", "wandb", "mlflow"] = "none"
    """"wandb" (Weights & Biases; the ``wandb`` extra) or "mlflow" (the ``mlflow`` extra): metrics as
    they come, the config at the start, the plots and figures at the end; "none": the run folder only."""
    project: str = "mtasp"
    """The W&B project, or the MLflow experiment, the run is filed under."""
    wandb_mode: Literal["auto", "online", "offline"] = "auto"
    """"auto": online if this machine is logged in to W&B (``wandb login`` or ``WANDB_API_KEY``),
    otherwise offline (a local run folder under ``RUN_DIR/wandb/``; ``wandb sync`` uploads it later)."""
    mlflow_uri: str = ""
    """MLflow tracking URI; empty: a local SQLite store, ``mlflow.db`` beside the run folder (so runs
    sharing a parent folder share one store), its artifacts in ``mlartifacts/`` beside it."""

    def validate(self) -> None:
        if not self.project.strip():
            self.fail("project", "must not be empty")


@dataclass(frozen=True)
class RunConfig(MTASPConfig):
    """One distributed MT-ASP run: the algorithm (see MTASPConfig), the launcher and the services."""

    RENAMED_KEYS: ClassVar[dict[str, str]] = {"replay": "offline"}

    launcher: LauncherConfig = field(default_factory=LauncherConfig)
    """How Algorithm 1 runs as trials."""
    services: ServicesConfig = field(default_factory=ServicesConfig)
    """Where the services are."""
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    """What the trainer saves to resume a killed run, and how often."""
    offline: OfflineConfig = field(default_factory=OfflineConfig)
    """Offline runs: the recorded goals to train on (docs/interns.md)."""
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    """An experiment tracker (W&B, MLflow) the run also goes to."""
    figures: FiguresConfig = field(default_factory=FiguresConfig)
    """The goal pictures in TensorBoard and ``RUN_DIR/figures/``."""

    def algorithm(self) -> MTASPConfig:
        """The algorithm part alone (what the learner and the in-process loop take)."""
        return MTASPConfig(**{f.name: getattr(self, f.name) for f in dataclasses.fields(MTASPConfig)})

    def validate(self) -> None:
        super().validate()
        from mtasp.tasks.catalog import TASK_NAMES

        if self.task not in TASK_NAMES:
            self.fail("task", f"unknown task '{self.task}'; known tasks: {', '.join(sorted(TASK_NAMES))}")


def valid_endpoint(url: str) -> bool:
    """``grpc://host:port`` with a port in 1..65535."""
    match = _ENDPOINT.match(url)
    return match is not None and 0 < int(match.group(1)) < 65536


def preset_names() -> list[str]:
    return sorted(path.stem for path in PRESET_DIR.glob("*.yaml"))


def preset_data(name: str, _within: tuple[str, ...] = ()) -> dict:
    """The plain data of preset ``name``; :class:`ConfigError` listing the presets if unknown.

    A preset may start from another: ``extends: OTHER`` folds its own sections into OTHER's
    (so a variant states only what it changes, and follows its base's fixes)."""
    path = PRESET_DIR / f"{name}.yaml"
    if not path.is_file():
        close = difflib.get_close_matches(name, preset_names(), n=1)
        hint = f"did you mean '{close[0]}'? " if close else ""
        within = f" (extended by preset '{_within[-1]}')" if _within else ""
        known = ", ".join(preset_names())
        raise ConfigError(f"unknown preset '{name}'{within}; {hint}known presets: {known}")
    data = read_file(path)
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ConfigError(f"preset '{name}': extends: expected a preset name, got {base!r}")
    if base == name or base in _within:
        raise ConfigError(f"preset '{name}': extends: '{base}' extends it in turn (a cycle)")
    return merge(preset_data(base, (*_within, name)), data)


def merge(base: dict, update: dict) -> dict:
    """``update`` folded into ``base``, section by section (a new dict)."""
    result = dict(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(result.get(key), dict):
            result[key] = merge(result[key], value)
        else:
            result[key] = value
    return result


def load_run_config(preset: str | None = None, path: str | Path | None = None,
                    overrides: list[str] | tuple[str, ...] = ()) -> RunConfig:
    """Defaults, then the preset, then the file at ``path``, then ``--set`` overrides."""
    data: dict = preset_data(preset) if preset else {}
    if path is not None:
        data = merge(data, read_file(path))
    return from_dict(RunConfig, apply_overrides(data, overrides))
