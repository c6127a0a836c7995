"""Run metrics: CSV tables in the run folder and the same scalars in TensorBoard.

(The embedded orchestrator's Prometheus metrics are another thing:
:mod:`mtasp.embedded.orchestrator.prometheus`.)

Two tables, both indexed by ``episode`` = the number of episodes trained so far:

* ``metrics.csv``: one row per training episode (goals, rewards, coverage, policy lag,
  losses, throughput);
* ``eval.csv``: one row per evaluation round (success rate on random goals).

Each table is rewritten atomically after every row (a reader never sees half a file; the
header is the union of every row's keys, so a loss that first appears late still gets a
column). TensorBoard gets ``TABLE/KEY`` scalars under ``tensorboard/``, and an experiment
tracker (:mod:`mtasp.run.tracking`), if the run has one, every new row.

Every evaluation row carries the run's budget so far on every axis (:func:`budget_axes`):
curves of different configs compare at equal episodes, goals, environment steps, updates
or wall time, whichever the reader picks.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from mtasp.atomic import atomic_write

if TYPE_CHECKING:
    from torch.utils.tensorboard import SummaryWriter

    from mtasp.run.tracking import Tracker

TABLES = ("metrics", "eval")
# The budget axes of an evaluation row; ``env_steps`` is teacher plus student steps (what a
# robot would pay for the curriculum; the intern's, when it trains alongside, are apart).
BUDGET_AXES = ("episode", "goals_proposed", "student_env_steps", "teacher_env_steps", "intern_env_steps",
               "env_steps", "student_updates", "teacher_updates", "intern_updates", "wall_s")


def budget_axes(counters: Mapping[str, int]) -> dict[str, int]:
    """The budget spent so far, from an :class:`~mtasp.learning.learner.MTASPLearner`'s counters.

    ``goals_proposed``: every goal handed to the student (a teacher's, valid or not, or a
    random one without curriculum); updates are summed over the teachers. Episode and wall
    time are the caller's.
    """
    teacher_updates = sum(count for key, count in counters.items()
                          if key.startswith("teacher/") and key.endswith("_updates"))
    student, teacher = int(counters.get("student_env_steps", 0)), int(counters.get("teacher_env_steps", 0))
    return {"goals_proposed": int(counters.get("rollouts", 0)), "student_env_steps": student,
            "teacher_env_steps": teacher, "intern_env_steps": int(counters.get("intern_env_steps", 0)),
            "env_steps": student + teacher, "student_updates": int(counters.get("student_updates", 0)),
            "teacher_updates": int(teacher_updates), "intern_updates": int(counters.get("intern_updates", 0))}


class MetricsLog:
    """Collects rows per table and mirrors them to CSV files and TensorBoard."""

    def __init__(self, run_dir: str | Path, tensorboard: bool = True, purge_step: int | None = None,
                 tracker: Tracker | None = None) -> None:
        """``purge_step``: a resumed run's first new step (TensorBoard drops older events from it on)."""
        self.run_dir = Path(run_dir)
        self.tracker = tracker
        self.rows: dict[str, list[dict[str, float | int | str]]] = {table: [] for table in TABLES}
        self._tensorboard, self._purge_step = tensorboard, purge_step
        self._writer: SummaryWriter | None = None

    def restore(self, rows: dict[str, list[dict[str, float | int | str]]]) -> None:
        """Start from these rows (a resumed run's kept ones) and rewrite each table with them."""
        for table, kept in rows.items():
            if table not in self.rows:
                raise KeyError(f"unknown metrics table '{table}'; tables: {', '.join(TABLES)}")
            self.rows[table] = [dict(row) for row in kept]
            if (self.run_dir / f"{table}.csv").exists():
                self._write_csv(table)

    def add(self, table: str, row: Mapping[str, float | int | str]) -> None:
        if table not in self.rows:
            raise KeyError(f"unknown metrics table '{table}'; tables: {', '.join(TABLES)}")
        self.rows[table].append(dict(row))
        self._write_csv(table)
        if (writer := self.writer) is not None:
            step = int(row["episode"])
            for key, value in row.items():
                if key != "episode" and isinstance(value, int | float) and math.isfinite(value):
                    writer.add_scalar(f"{table}/{key}", value, step)
            writer.flush()
        if self.tracker is not None:
            self.tracker.log_metrics(table, row)

    @property
    def writer(self) -> SummaryWriter | None:
        """The TensorBoard writer (None without TensorBoard, or once closed): the goal figures go there too.

        Opened on first use: importing TensorBoard takes a few tenths of a second, which a
        trainer's start does not wait for (it opens the writer while the first trials run).
        """
        if self._writer is None and self._tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(str(self.run_dir / "tensorboard"), purge_step=self._purge_step)
        return self._writer

    def _write_csv(self, table: str) -> None:
        rows = self.rows[table]
        columns = list(dict.fromkeys(key for row in rows for key in row))
        text = io.StringIO()
        writer = csv.DictWriter(text, fieldnames=columns, restval="")
        writer.writeheader()
        writer.writerows(rows)
        atomic_write(self.run_dir / f"{table}.csv", text.getvalue().encode("utf-8"), durable=False)

    def close(self) -> None:
        self._tensorboard = False  # no writer after this
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def read_table(run_dir: str | Path, table: str) -> list[dict[str, str]]:
    """The rows of ``TABLE.csv`` in a run folder ([] if it does not exist yet)."""
    path = Path(run_dir) / f"{table}.csv"
    if not path.exists():
        return []
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))
