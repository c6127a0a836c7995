"""Resuming a killed run: what of the run folder the checkpoint vouches for, and what goes.

A run killed after its checkpoint of episode ``E`` (``RUN/checkpoint``, see
:mod:`mtasp.run.checkpoint`) restarts episode ``E`` from the beginning. What the killed run
wrote about episode ``E`` and later is dropped, so that the restarted episode does not
write it twice:

* ``goals.jsonl``: the checkpoint records how many records (and bytes) belong to the
  episodes before ``E``; the dataset is cut there (goals of the restarted episode are
  recorded again when it runs again, with the trial ids of the new trials);
* ``metrics.csv`` keeps the rows of episodes ``<= E``, ``eval.csv`` those of rounds ``< E``
  (the evaluation round at ``E`` runs again, on the same weights).

:func:`plan_resume` only reads and checks (a damaged checkpoint, a goal dataset that does
not match it or is of another task, a missing checkpoint of a run that went on, algorithm
settings edited since the checkpoint: a :class:`~mtasp.errors.UserError` naming the file
or the key, nothing changed); :func:`cut_goal_dataset` then makes the cut.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from mtasp.atomic import truncate_durably
from mtasp.config.algorithm import MTASPConfig
from mtasp.config.base import from_dict, read_file, to_dict
from mtasp.config.run import RunConfig
from mtasp.errors import UserError
from mtasp.run.checkpoint import STATE, TrainerState, checkpoint_dir, verify_checkpoint
from mtasp.run.goal_dataset import FILE_NAME as GOALS_FILE
from mtasp.run.goal_dataset import GoalRecord
from mtasp.run.metrics import read_table


@dataclass
class ResumePoint:
    """Where a resumed run starts, and what it keeps of the killed one."""

    state: TrainerState                 # episode 0 and empty when there is no checkpoint yet
    has_checkpoint: bool
    goals: list[GoalRecord] = field(default_factory=list)       # the records kept
    rows: dict[str, list[dict[str, str]]] = field(default_factory=dict)  # table -> rows kept

    @property
    def episode(self) -> int:
        return self.state.episode


# Settings a resume may find changed in config.yaml: they extend or place the run, and shape no
# saved state. Any other algorithm setting changed since the checkpoint is refused by name.
RESUMABLE_CHANGES = frozenset({"curriculum.episodes", "curriculum.student_step_budget", "device",
                               "torch_threads"})


def plan_resume(run_dir: Path, config: MTASPConfig) -> ResumePoint:
    """Check ``run_dir`` against its checkpoint (read-only) and say what a resume keeps."""
    run_dir = Path(run_dir)
    task = config.task
    manifest = verify_checkpoint(run_dir)
    if manifest is None:
        refuse_restart_over(run_dir)
    elif manifest["task"] != task:
        raise UserError(f"{checkpoint_dir(run_dir)}: a checkpoint of task '{manifest['task']}', but "
                        f"{run_dir / 'config.yaml'} says '{task}'; nothing was changed")
    state = TrainerState()
    if manifest is not None:
        check_unchanged(run_dir, config)
        document = json.loads((checkpoint_dir(run_dir) / STATE).read_text())
        state = TrainerState(**document["trainer"])
    goals = check_goal_dataset(run_dir / GOALS_FILE, task, state)
    episode = state.episode
    rows = {"metrics": [r for r in read_table(run_dir, "metrics") if _episode(r) <= episode],
            "eval": [r for r in read_table(run_dir, "eval") if _episode(r) < episode]}
    return ResumePoint(state, manifest is not None, goals, rows)


def refuse_restart_over(run_dir: Path) -> None:
    """No checkpoint: a resume would start from episode 0. Refuse it where the run has gone further."""
    # Goals alone may be an episode 0 that never reached its first checkpoint (mtasp local
    # checkpoints after episode 1): they are cut, and the restart is the resume.
    done = len(read_table(run_dir, "metrics"))
    registry = run_dir / "registry"
    versions = sum(1 for _ in registry.glob("*/v*.json")) if registry.is_dir() else 0
    if done or versions:
        raise UserError(f"{checkpoint_dir(run_dir)} is missing, but the run went on ({done} episodes in "
                        f"metrics.csv, {versions} archived model versions): a resume would start it again "
                        "from episode 0 and write those episodes twice. Put the checkpoint folder back, or "
                        "start a new run (another --run-dir, or --overwrite); nothing was changed")


def check_unchanged(run_dir: Path, config: MTASPConfig) -> None:
    """The algorithm settings of ``config.yaml`` are those the checkpoint was written with."""
    path = checkpoint_dir(run_dir) / "config.yaml"
    saved = flatten(to_dict(from_dict(MTASPConfig, read_file(path))))
    now = flatten(to_dict(config.algorithm() if isinstance(config, RunConfig) else config))
    changed = sorted(key for key in saved.keys() | now.keys()
                     if saved.get(key) != now.get(key) and key not in RESUMABLE_CHANGES)
    if changed:
        listed = "; ".join(f"{key}: {saved.get(key)!r} in the checkpoint, {now.get(key)!r} now"
                           for key in changed)
        allowed = ", ".join(sorted(RESUMABLE_CHANGES))
        raise UserError(f"{run_dir / 'config.yaml'} was edited since the checkpoint ({listed}). A resume "
                        "continues the run as it was: put the value back, or start a new run with the new "
                        f"setting (only {allowed} may change); nothing was changed")


def flatten(data: dict, prefix: str = "") -> dict[str, object]:
    """``{"td3": {"tau": 1}}`` -> ``{"td3.tau": 1}``."""
    flat: dict[str, object] = {}
    for key, value in data.items():
        if isinstance(value, dict):
            flat.update(flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _episode(row: dict[str, str]) -> int:
    return int(float(row["episode"]))


def check_goal_dataset(path: Path, task: str, state: TrainerState) -> list[GoalRecord]:
    """The records of ``path`` that the checkpoint vouches for; UserError naming the file if it cannot."""
    if not path.exists():
        if state.goal_records:
            raise UserError(f"{path} is missing, but the checkpoint (episode {state.episode}) says it "
                            f"holds {state.goal_records} goals; nothing was changed")
        return []
    data = path.read_bytes()
    complete = data[:data.rfind(b"\n") + 1]
    records: list[GoalRecord] = []
    for number, line in enumerate(complete.decode("utf-8", errors="replace").splitlines(), start=1):
        try:
            record = GoalRecord.from_json(line)
        except (ValueError, KeyError, TypeError) as error:
            if len(records) < state.goal_records:
                raise UserError(f"{path}:{number}: not a goal record ({error}); "
                                "nothing was changed") from None
            break  # after the checkpoint's part: cut off anyway
        if record.start_state.task != task:
            raise UserError(f"{path}:{number}: a goal of task '{record.start_state.task}', but this run's "
                            f"task is '{task}' (a goal dataset from another run?); nothing was changed")
        records.append(record)
    kept = len(complete[:state.goal_bytes].splitlines())
    boundary = state.goal_bytes == 0 or data[state.goal_bytes - 1:state.goal_bytes] == b"\n"
    if len(data) < state.goal_bytes or not boundary or kept != state.goal_records or len(records) < kept:
        raise UserError(f"{path} does not match the checkpoint of episode {state.episode} "
                        f"({state.goal_records} records in {state.goal_bytes} bytes; the file has "
                        f"{len(data)} bytes): was it replaced or cut? nothing was changed")
    return records[:kept]


def cut_goal_dataset(path: Path, state: TrainerState) -> None:
    """Drop the goals of episodes the checkpoint does not include (after :func:`check_goal_dataset`)."""
    if path.exists() and path.stat().st_size != state.goal_bytes:
        truncate_durably(path, state.goal_bytes)
