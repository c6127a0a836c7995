"""A finished cell's compact result: what a results folder (meant to be committed) holds per cell.

``RESULTS/CONFIG/seedK/`` gets, from the cell's run folder:

* ``config.yaml``: the cell's full config;
* ``eval.csv``: every evaluation row (success rates and the budget axes), one row per round
  (a distributed run's student and intern rows of one round are merged);
* ``metrics.csv``: a few columns per episode (coverage, goal validity, training success,
  goals proposed, wall time);
* ``summary.json`` (written last: its presence marks the cell finished): the cell, the final
  budget on every axis, final success, AUC, the budget to sustained 90%, coverage, intern.

and, for a cell an offline config trains on, ``goals.jsonl.gz``: the goal dataset archived
(about 0.9 MB for a 300-episode driving cell), so the offline cell can run in a later sitting,
on another machine, after the work folder is gone. No weights or replay buffers: those stay in
the work folder.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import shutil
from pathlib import Path
from typing import Any

from mtasp.atomic import atomic_write, replace_directory, staging_dir
from mtasp.config.base import from_dict, read_file
from mtasp.config.run import RunConfig
from mtasp.errors import UserError
from mtasp.experiment.spec import Cell
from mtasp.experiment.stats import auc, sustained_index
from mtasp.run.goal_dataset import ARCHIVE_NAME, FILE_NAME, archive_goal_dataset
from mtasp.run.metrics import BUDGET_AXES, read_table
from mtasp.trial.plan import evaluation_seeds

SUMMARY = "summary.json"
THRESHOLD = 0.9
LATE_EVALUATIONS = 3  # late_success: the mean of this many last evaluations
METRICS_COLUMNS = ("episode", "trials", "goals_proposed", "coverage", "goal_validity", "student_success",
                   "intern_success", "wall_s", "cpu_s")


def eval_rows(run_dir: Path) -> list[dict[str, float]]:
    """The evaluation rows of a run folder, one per round (rows of one episode merged), as numbers."""
    merged: dict[float, dict[str, float]] = {}
    for row in read_table(run_dir, "eval"):
        values = {key: float(value) for key, value in row.items() if value not in ("", None)}
        merged.setdefault(values["episode"], {}).update(values)
    return [merged[episode] for episode in sorted(merged)]


def slim_metrics(run_dir: Path) -> list[dict[str, float]]:
    """The per-episode columns a result keeps; ``goals_proposed`` counted from the trials if absent."""
    rows, proposed = [], 0
    for row in read_table(run_dir, "metrics"):
        proposed += int(float(row.get("trials") or 0))
        slim = {key: row[key] for key in METRICS_COLUMNS if row.get(key, "") != ""}
        slim["goals_proposed"] = row.get("budget/goals_proposed") or str(proposed)
        rows.append({key: float(value) for key, value in slim.items()})
    return rows


def summarize(cell: Cell, rows: list[dict[str, float]], metrics: list[dict[str, float]]) -> dict[str, Any]:
    """The summary of a finished cell (see the module docstring)."""
    if not rows:
        raise ValueError(f"cell {cell.key}: no evaluation rows")
    episodes = [row["episode"] for row in rows]
    success = [row.get("success_rate", 0.0) for row in rows]
    index = sustained_index(success, THRESHOLD)
    grid = cell.grid
    summary: dict[str, Any] = {
        "config": grid.name, "order": cell.order, "seed": cell.seed, "kind": grid.kind,
        "teachers": grid.teachers,
        "baseline": grid.baseline, "offline_from": grid.offline_from,
        "final_budget": {axis: rows[-1].get(axis) for axis in BUDGET_AXES},
        "cpu_s": rows[-1].get("cpu_s"),  # in-process runs: the CPU time the cell used
        "final_success": success[-1], "auc_episodes": auc(episodes, success),
        f"sustained_{int(THRESHOLD * 100)}": (None if index is None else
                                              {axis: rows[index].get(axis) for axis in BUDGET_AXES}),
        "final_coverage": rows[-1].get("goal_coverage", metrics[-1].get("coverage") if metrics else None),
    }
    if any("intern_success_rate" in row for row in rows):
        intern = [row.get("intern_success_rate", 0.0) for row in rows]
        summary.update(intern_final_success=intern[-1], intern_auc_episodes=auc(episodes, intern))
    return summary


def collect(cell: Cell, run_dir: Path, result_dir: Path, keep_goals: bool = False) -> dict[str, Any]:
    """Write ``result_dir`` (whole, atomically) from the finished run in ``run_dir``; the summary.
    With ``keep_goals`` (the cell is an offline cell's source), its goal dataset is archived too."""
    rows, metrics = eval_rows(run_dir), slim_metrics(run_dir)
    summary = summarize(cell, rows, metrics)
    result_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = staging_dir(result_dir)
    staging.mkdir()
    shutil.copyfile(run_dir / "config.yaml", staging / "config.yaml")
    (staging / "eval.csv").write_text(_csv(rows))
    if metrics:
        (staging / "metrics.csv").write_text(_csv(metrics))
    if keep_goals:
        archive_goal_dataset(run_dir / FILE_NAME, staging / ARCHIVE_NAME)
    atomic_write(staging / SUMMARY, (json.dumps(summary, indent=1) + "\n").encode())
    replace_directory(staging, result_dir)
    return summary


Rows = list[dict[str, float]]


def read_results(results: Path) -> list[tuple[dict[str, Any], Rows, Rows]]:
    """Every finished cell under ``results``: (summary, evaluation rows, metrics rows).

    Each summary gains ``evaluated_on`` (:func:`evaluation_set` of the cell's config; None without
    one), so that differences paired by seed can check that both sides played the same turns.
    """
    found = []
    for path in sorted(results.glob(f"*/*/{SUMMARY}")):
        folder = path.parent
        if folder.name.startswith(".") or folder.parent.name.startswith("."):
            continue  # a result still being written (mtasp.atomic's staging folder)
        summary = json.loads(path.read_text())
        config = folder / "config.yaml"
        summary["evaluated_on"] = evaluation_set(config) if config.is_file() else None
        rows = _read_numbers(folder / "eval.csv")
        if not rows:  # every finished run evaluates at least once (episode 0): the file is damaged
            raise UserError(f"{folder / 'eval.csv'} holds no evaluations; move {folder} away and run "
                            "the grid again to redo the cell")
        summary.update(late_successes(rows))
        found.append((summary, rows, _read_numbers(folder / "metrics.csv")))
    return found


def late_successes(rows: list[dict[str, float]]) -> dict[str, float]:
    """``late_success`` (and ``intern_late_success``): the mean success of the last
    :data:`LATE_EVALUATIONS` evaluations. One evaluation on 100 goals moves by about 0.1 from one
    round to the next while a learner still improves, so this is the end of a run with less noise
    than ``final_success`` alone (which stays the primary number)."""
    late = rows[-LATE_EVALUATIONS:]
    out = {"late_success": sum(row.get("success_rate", 0.0) for row in late) / len(late)}
    if any("intern_success_rate" in row for row in rows):  # as summarize() reads the intern's rows
        out["intern_late_success"] = sum(row.get("intern_success_rate", 0.0) for row in late) / len(late)
    return out


def evaluation_set(config_path: Path) -> str:
    """A digest of what a cell's evaluations played: its task, the student's horizon and the
    evaluation turns' seeds (hence their start states and goals). Two cells with the same digest
    were scored on the same turns, whatever else their configs set (the simulation's settings
    included: like the networks, they are what a comparison compares)."""
    config = from_dict(RunConfig, read_file(config_path)).algorithm()
    played = [config.task, config.curriculum.student_steps, evaluation_seeds(config).tolist()]
    return hashlib.sha256(json.dumps(played, sort_keys=True).encode()).hexdigest()[:16]


def _read_numbers(path: Path) -> list[dict[str, float]]:
    if not path.is_file():
        return []
    with path.open(newline="") as handle:
        return [{key: float(value) for key, value in row.items() if value != ""}
                for row in csv.DictReader(handle)]


def _csv(rows: list[dict[str, float]]) -> str:
    columns = list(dict.fromkeys(key for row in rows for key in row))
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=columns, restval="")
    writer.writeheader()
    writer.writerows({key: _number(value) for key, value in row.items()} for row in rows)
    return text.getvalue()


def _number(value: float) -> int | float:
    return int(value) if float(value).is_integer() else value
