"""The run folder of an in-process run (``mtasp local``): the files ``mtasp train`` writes.

:func:`mtasp.learning.loop.run_algorithm1`, given a run folder, writes through a
:class:`LocalRunFolder`:

* first ``config.yaml`` and ``run.json``;
* after each episode: its goals in ``goals.jsonl`` (:mod:`mtasp.run.goal_dataset`; a teacher's
  goal with its index, a no-curriculum random goal with teacher -1), one ``metrics.csv`` row,
  and every ``checkpoint.every`` episodes the checkpoint, in the trainer's format
  (:mod:`mtasp.run.checkpoint`; the loop's own generator rides in ``TrainerState.loop_rng``);
* after each evaluation: one ``eval.csv`` row, with the budget axes (:func:`budget_axes`) and
  ``cpu_s``, the CPU time the run has used (what a grid of runs costs, whatever the load);
* TensorBoard scalars of both tables, and ``plot.png`` at the end.

So ``mtasp plot``, ``mtasp eval`` and ``mtasp train --from-goals`` work on a local run as on a
distributed one. With ``resume`` the folder is checked against its checkpoint and cut back to
it exactly as the trainer does (:mod:`mtasp.run.resume`); the loop restarts the episode the
checkpoint lacks, from the checkpoint's learner, generator and goals.
"""

from __future__ import annotations

import json
import sys
import time
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from time import process_time
from typing import Any

import numpy as np

from mtasp.atomic import atomic_write
from mtasp.config.algorithm import MTASPConfig
from mtasp.config.base import save_config
from mtasp.config.run import CheckpointConfig
from mtasp.learning.learner import MTASPLearner
from mtasp.run.checkpoint import TrainerState, load_checkpoint, save_checkpoint
from mtasp.run.goal_dataset import FILE_NAME as GOALS_FILE
from mtasp.run.goal_dataset import GoalDatasetWriter, GoalRecord
from mtasp.run.metrics import MetricsLog, budget_axes
from mtasp.run.plots import plot_run
from mtasp.run.resume import cut_goal_dataset, plan_resume
from mtasp.tasks.base import GoalTask
from mtasp.trial.rollout import Rollout


@dataclass
class LoopState:
    """Where the loop starts: episode 0, or a resumed run's checkpoint."""

    episode: int = 0
    wall_s: float = 0.0
    rng_state: dict[str, Any] = field(default_factory=dict)   # empty: the loop's fresh generator
    goals: list[np.ndarray] = field(default_factory=list)     # the valid goals so far (coverage)
    losses: dict[str, float] = field(default_factory=dict)    # the last update's (evaluation rows show them)


class LocalRunFolder:
    """Writes an in-process run's folder; see the module docstring for what and when."""

    def __init__(self, run_dir: str | Path, config: MTASPConfig, task: GoalTask, resume: bool = False,
                 tensorboard: bool = True) -> None:
        self.run_dir, self.config, self.task = Path(run_dir), config, task
        # Check a resumed folder against its checkpoint before anything is written to it.
        self.point = plan_resume(self.run_dir, config) if resume else None
        self.checkpoint: CheckpointConfig = getattr(config, "checkpoint", CheckpointConfig())
        self.tensorboard = tensorboard
        self._teacher_goals: dict[int, list[np.ndarray]] = defaultdict(list)
        self._records = 0
        self._checkpointed = -1
        self._cpu_start = process_time()

    def start(self, learner: MTASPLearner) -> LoopState:
        """Open the folder (a new one, or a resumed one cut back to its checkpoint)."""
        point = self.point
        if point is None:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            save_config(self.config, self.run_dir / "config.yaml")
            _write_run_json(self.run_dir)
        restored = load_checkpoint(self.run_dir, learner) if point and point.has_checkpoint else None
        state = restored or TrainerState()
        if point is not None:
            cut_goal_dataset(self.run_dir / GOALS_FILE, state)
            _note_resume(self.run_dir, state.episode)
        self.goals = GoalDatasetWriter(self.run_dir / GOALS_FILE)
        self.metrics = MetricsLog(self.run_dir, tensorboard=self.tensorboard,
                                  purge_step=state.episode + 1 if point is not None else None)
        kept = point.goals if point is not None else []
        for record in kept:
            if record.valid:
                self._teacher_goals[record.teacher].append(record.goal)
        if point is not None:
            kept_rows: dict[str, list[dict[str, float | int | str]]] = {
                table: [{key: value for key, value in row.items()} for row in rows]
                for table, rows in point.rows.items()}
            self.metrics.restore(kept_rows)
        self._records = state.goal_records
        self._checkpointed = state.episode if restored else -1
        self._cpu_start = process_time() - state.cpu_s  # a resumed run counts the CPU its checkpoint had
        return LoopState(state.episode, state.wall_s, dict(state.loop_rng),
                         [r.goal for r in kept if r.valid], _last_losses(point.rows if point else {}))

    def evaluation(self, row: Mapping[str, float | int]) -> None:
        self.metrics.add("eval", {**row, "cpu_s": self.cpu_s()})

    def cpu_s(self) -> float:
        return process_time() - self._cpu_start

    def episode_done(self, episodes_trained: int, rollouts: list[Rollout], losses: Mapping[str, float],
                     learner: MTASPLearner, rng: np.random.Generator, wall_s: float) -> None:
        """Record episode ``episodes_trained - 1``: its goals, its metrics row, the checkpoint if due."""
        episode = episodes_trained - 1
        records = [GoalRecord(episode=episode, teacher=r.teacher_index, trial=f"local-e{episode:05d}-{i:04d}",
                              start_state=r.start_state, goal=r.goal, valid=r.goal_valid,
                              reason=r.invalid_reason, student_success=r.student_success)
                   for i, r in enumerate(rollouts) if r.goal is not None]
        self._records += self.goals.append(records)
        for record in records:
            if record.valid:
                self._teacher_goals[record.teacher].append(record.goal)
        self.metrics.add("metrics", self._episode_row(episodes_trained, rollouts, losses, learner, wall_s))
        due = episodes_trained % self.checkpoint.every == 0
        if due or episodes_trained >= self.config.curriculum.episodes:
            self.save(learner, episodes_trained, rng, wall_s)

    def save(self, learner: MTASPLearner, episodes_trained: int, rng: np.random.Generator,
             wall_s: float) -> None:
        state = TrainerState(episode=episodes_trained, wall_s=wall_s, goal_records=self._records,
                             goal_bytes=self.goals.size(), loop_rng=dict(rng.bit_generator.state),
                             cpu_s=self.cpu_s())
        save_checkpoint(self.run_dir, learner, state, self.checkpoint.buffer_tail)
        self._checkpointed = episodes_trained

    def close(self, learner: MTASPLearner | None = None, episodes_trained: int = 0,
              rng: np.random.Generator | None = None, wall_s: float = 0.0) -> None:
        """Release the files; with ``learner`` (a run that ended normally) checkpoint and plot first."""
        try:
            if learner is not None and rng is not None and self._checkpointed != episodes_trained:
                self.save(learner, episodes_trained, rng, wall_s)
            if learner is not None and (self.metrics.rows["eval"] or self.metrics.rows["metrics"]):
                plot_run(self.run_dir)
        finally:
            self.goals.close()
            self.metrics.close()

    def _episode_row(self, episodes_trained: int, rollouts: list[Rollout], losses: Mapping[str, float],
                     learner: MTASPLearner, wall_s: float) -> dict[str, float | int]:
        valid = [r for r in rollouts if r.goal_valid]
        grid = self.task.coverage_grid
        everything = [g for goals in self._teacher_goals.values() for g in goals]
        row: dict[str, float | int] = {
            "episode": episodes_trained, "trials": len(rollouts),
            "goal_validity": len(valid) / max(len(rollouts), 1),
            "student_success": _mean([r.student_success for r in valid]),
            "coverage": grid.coverage(np.asarray(everything)) if everything else 0.0,
        }
        if self.config.curriculum.mode == "teachers":
            for k in range(self.config.curriculum.n_teachers):
                goals = self._teacher_goals.get(k, [])
                row[f"coverage_teacher_{k}"] = grid.coverage(np.asarray(goals)) if goals else 0.0
        if self.config.curriculum.train_intern:
            row["intern_success"] = _mean([r.intern_success for r in valid if r.intern is not None])
        row["env_steps"] = sum(p.steps for r in rollouts for p in (r.teacher, r.student, r.intern)
                               if p is not None)
        row["wall_s"], row["cpu_s"] = wall_s, self.cpu_s()
        row.update({f"budget/{key}": value for key, value in budget_axes(learner.counters).items()})
        row.update({f"loss/{key}": value for key, value in sorted(losses.items())})
        return row


def _last_losses(rows: Mapping[str, list[dict[str, str]]]) -> dict[str, float]:
    """The losses of the last kept metrics row (``loss/KEY`` columns), as the update returned them."""
    kept = rows.get("metrics", [])
    if not kept:
        return {}
    return {key.removeprefix("loss/"): float(value) for key, value in kept[-1].items()
            if key.startswith("loss/") and value != ""}


def _mean(values: list) -> float:
    return float(np.mean(values)) if values else 0.0


def _write_run_json(run_dir: Path) -> None:
    info = {"run_id": f"local-{time.strftime('%Y%m%d-%H%M%S')}", "command": sys.argv, "in_process": True,
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    atomic_write(run_dir / "run.json", (json.dumps(info, indent=2) + "\n").encode())


def _note_resume(run_dir: Path, episode: int) -> None:
    path = run_dir / "run.json"
    info = json.loads(path.read_text()) if path.is_file() else {}
    info.setdefault("resumed", []).append({"at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "command": sys.argv,
                                           "from_episode": episode})
    atomic_write(path, (json.dumps(info, indent=2) + "\n").encode())
