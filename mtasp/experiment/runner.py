"""``mtasp experiment run``: every cell of a spec's grid, resumable, ``--jobs`` at a time.

Each cell runs as its own process (``python -m mtasp local ...``, or ``mtasp train`` on the
Cogment stack with ``--stack``), with one torch thread and ``OMP_NUM_THREADS=1``: one core
per cell. Its run folder is ``WORK/CONFIG/seedK/`` (checkpoints, goal dataset, logs: not
meant to be committed) and its output goes to ``WORK/CONFIG/seedK.log``. When it exits
cleanly its compact result goes to ``RESULTS/CONFIG/seedK/`` (:mod:`mtasp.experiment.results`).

Killed at any moment (Ctrl-C, ``kill -9``: the cells die with the runner), a rerun:

* skips every cell whose result is in RESULTS;
* collects a cell whose run finished but was not collected yet;
* resumes a cell whose run folder has a checkpoint (``--resume``), from that checkpoint;
* starts the others afresh (a run folder without a checkpoint is replaced).

Cells run seed-major (every config at the first seed, then the next: a grid stopped between
sittings is balanced). Offline-intern cells wait for their source cell (same seed), whose
recorded goals they train on: its run folder's ``goals.jsonl``, or, once that folder is gone,
the archive ``goals.jsonl.gz`` its result keeps (every offline source's result does; one
collected before results kept it gets it on the next run while its run folder is still here).
A cell whose run folder another process holds (a second sitting beside this one) is left to
it, with its offline cells, and the status is then 3, as when cells are left for later.
A failed cell is reported with its log and the others go on; the exit status is then 1.
A result or run folder made with another config than the spec's now (an edited spec) is
an error naming it, before anything runs: results of two configs never mix.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from mtasp.config.base import ConfigError, from_dict, read_file, save_config, to_dict
from mtasp.errors import UserError
from mtasp.experiment.results import SUMMARY, collect
from mtasp.experiment.spec import SCRIPTED, Cell, ExperimentSpec, cells
from mtasp.run import lock as run_lock
from mtasp.run.goal_dataset import ARCHIVE_NAME, FILE_NAME, archive_goal_dataset, dataset_in
from mtasp.run.metrics import read_table
from mtasp.stack.processes import die_with_parent

if TYPE_CHECKING:
    from tqdm import tqdm

CHILD_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
CELLS_LEFT = 3  # run_grid's status when --start-for stopped it with cells left
PROGRESS_S = 1.0  # how often the progress bar shows the running cells' episodes


@dataclass
class Grid:
    """Where a spec's cells run and land, and how."""

    spec: ExperimentSpec
    results: Path
    work: Path
    stack: bool = False
    only: tuple[str, ...] = ()
    """Run only these configs (and the sources of their offline cells); empty: every config."""
    failed: dict[str, str] = field(default_factory=dict)
    elsewhere: dict[str, int | None] = field(default_factory=dict)
    """Cells another process is running now (their run folder's lock is held), by key: the holder's pid."""

    def cells(self) -> list[Cell]:
        """The cells to run, each keeping its config's place in the whole spec (tables follow it)."""
        if not self.only:
            return cells(self.spec)
        wanted = set(self.only) | {g.offline_from for g in self.spec.configs if g.name in self.only}
        return [cell for cell in cells(self.spec) if cell.grid.name in wanted]

    def run_dir(self, cell: Cell) -> Path:
        return self.work / cell.grid.name / f"seed{cell.seed}"

    def result_dir(self, cell: Cell) -> Path:
        return self.results / cell.grid.name / f"seed{cell.seed}"

    def log(self, cell: Cell) -> Path:
        return self.work / cell.grid.name / f"seed{cell.seed}.log"

    def done(self, cell: Cell) -> bool:
        return (self.result_dir(cell) / SUMMARY).is_file()

    def is_source(self, cell: Cell) -> bool:
        """Whether an offline config trains on this cell's goals (its result then keeps them)."""
        return any(other.offline_from == cell.grid.name for other in self.spec.configs)

    def goals_of(self, cell: Cell) -> Path:
        """The folder holding ``cell``'s goal dataset: its run folder, else its result's archive."""
        for folder in (self.run_dir(cell), self.result_dir(cell)):
            if dataset_in(folder) is not None:
                return folder
        raise UserError(f"the goals of cell {cell.key} are neither in {self.run_dir(cell)}/{FILE_NAME} "
                        f"nor in {self.result_dir(cell)}/{ARCHIVE_NAME} (its result predates archived goals "
                        f"and its run folder is gone: remove {self.result_dir(cell)} to run it again)")


def command(grid: Grid, cell: Cell) -> list[str]:
    """The command line of ``cell``: a fresh start, or a resume from its checkpoint."""
    run_dir = grid.run_dir(cell)
    stack = (grid.stack and cell.grid.kind == "train" and cell.config is not None
             and cell.config.curriculum.mode == "teachers")
    tool = [sys.executable, "-m", "mtasp", "train" if stack else "local"]
    quiet = ["--no-progress"] if stack else ["--quiet"]
    if (run_dir / "checkpoint" / "manifest.json").is_file():
        return [*tool, "--resume", str(run_dir), *quiet]
    fresh = ["--run-dir", str(run_dir), "--overwrite", *quiet]
    if cell.grid.kind == "offline":
        source = grid.goals_of(source_cell(grid, cell))
        return [*tool, "--from-goals", str(source), *fresh, *[f"--set={item}" for item in cell.overrides]]
    config_file = run_dir.with_suffix(".yaml")
    config_file.parent.mkdir(parents=True, exist_ok=True)
    save_config(cell.config, config_file)
    baseline = ["--baseline", cell.grid.baseline] if cell.grid.kind in SCRIPTED else []
    return [*tool, "--config", str(config_file), *fresh, *baseline]


def source_cell(grid: Grid, cell: Cell) -> Cell:
    """The cell whose goals offline ``cell`` trains on."""
    return next(c for c in cells(grid.spec) if c.key == cell.source_key)


def finished_run(run_dir: Path) -> bool:
    """Whether the run folder holds a finished run: its final evaluation and, if it trains, the checkpoint."""
    from mtasp.config.base import from_dict, read_file
    from mtasp.config.run import RunConfig

    if not (run_dir / "config.yaml").is_file() or not (run_dir / "checkpoint" / "manifest.json").is_file():
        return False
    episodes = from_dict(RunConfig, read_file(run_dir / "config.yaml")).curriculum.episodes
    return any(int(float(row["episode"])) >= episodes for row in read_table(run_dir, "eval"))


def check_configs(grid: Grid) -> None:
    """A :class:`UserError` naming the first result or run folder whose config is not its cell's.

    A saved config is read as a config first, so a key added since it was written compares as its
    default: a new option whose default keeps the old behaviour leaves a finished grid valid.
    """
    for cell in cells(grid.spec):
        if cell.config is None:
            continue  # an offline cell's config is its source run's, made offline
        expected = to_dict(cell.config)
        for folder in (grid.result_dir(cell), grid.run_dir(cell)):
            path = folder / "config.yaml"
            if path.is_file() and _saved_config(path, type(cell.config)) != expected:
                raise UserError(f"{path} is not the config the spec gives cell {cell.key} now (was the spec "
                                f"edited?); move {folder} away to run the cell again with the new config")


def _saved_config(path: Path, kind: type) -> dict:
    try:
        return to_dict(from_dict(kind, read_file(path)))
    except ConfigError as error:
        raise UserError(f"{path} is not a config this version reads ({error}); move {path.parent} away "
                        "to run the cell again") from None


def run_grid(grid: Grid, jobs: int, progress: bool = True, start_for_s: float | None = None) -> int:
    """Run every unfinished cell, ``jobs`` at a time; 0 if all finished, 1 if some failed, else 3.

    With ``start_for_s``, no cell starts after that many seconds: the running ones finish, and
    the grid stops with the others left for the next sitting (status :data:`CELLS_LEFT`).
    """
    from tqdm import tqdm

    stop_starting = None if start_for_s is None else time.monotonic() + start_for_s

    check_configs(grid)
    every = grid.cells()  # builds and checks every cell's config: once
    archive_missing_goals(grid, every)
    todo = sorted((cell for cell in every if not grid.done(cell)), key=lambda c: run_order(grid.spec, c))
    total = len(every)
    bar = tqdm(total=total, initial=total - len(todo), unit="cell", desc=grid.spec.name, disable=not progress)
    running: dict[int, tuple[Cell, subprocess.Popen]] = {}
    try:
        while todo or running:
            starting = stop_starting is None or time.monotonic() < stop_starting
            if starting:
                _fill(grid, todo, running, jobs, bar)
            if running:
                _reap(grid, running, bar)
            elif not starting:
                break
    except KeyboardInterrupt:
        _stop(running)
        raise
    finally:
        bar.close()
    for key, reason in grid.failed.items():
        print(f"mtasp experiment: cell {key} failed: {reason}", file=sys.stderr)
    for key, pid in grid.elsewhere.items():
        by = f"process {pid} runs it" if pid else "its source cell runs elsewhere"
        print(f"mtasp experiment: cell {key} was left to another sitting ({by}); run the grid "
              "again once that is done to collect it", file=sys.stderr)
    if grid.failed:
        return 1
    if todo:
        print(f"mtasp experiment: --start-for is over; {len(todo)} cells left for the next sitting "
              f"(from {todo[0].key})", file=sys.stderr)
    return CELLS_LEFT if todo or grid.elsewhere else 0


def _fill(grid: Grid, todo: list[Cell], running: dict[int, tuple[Cell, subprocess.Popen]], jobs: int,
          bar: tqdm) -> None:
    """Launch ready cells until every job slot runs one or none is ready. A cell that does not
    take a slot (collected, failed to start, left to another sitting) frees it for the next."""
    while ready := _ready(grid, todo, running, jobs):
        for cell in ready:
            todo.remove(cell)
            _launch(grid, cell, running, bar)


def archive_missing_goals(grid: Grid, every: list[Cell]) -> None:
    """Archive into its result the goals of every finished source cell collected before results
    kept them, while its run folder still holds them (the offline cells can then run anywhere)."""
    for cell in every:
        archive = grid.result_dir(cell) / ARCHIVE_NAME
        if (grid.is_source(cell) and grid.done(cell) and not archive.is_file()
                and finished_run(grid.run_dir(cell)) and (grid.run_dir(cell) / FILE_NAME).is_file()):
            archive_goal_dataset(grid.run_dir(cell) / FILE_NAME, archive)


def _launch(grid: Grid, cell: Cell, running: dict[int, tuple[Cell, subprocess.Popen]], bar: tqdm) -> None:
    """Start ``cell`` (or collect it, if its run already finished); a cell that cannot start fails alone.

    A cell whose run folder a live trainer holds (another sitting of this grid, started beside
    this one) is left to it: starting it here would resume or overwrite the folder under it.
    """
    state = run_lock.probe(grid.run_dir(cell))
    if state is not None and state.held:
        grid.elsewhere[cell.key] = state.pid
        return
    if finished_run(grid.run_dir(cell)):
        _finish(grid, cell, 0, bar)
        return
    try:
        process = _start(grid, cell)
    except UserError as error:  # e.g. an offline cell's source folder is gone: the others go on
        grid.failed[cell.key] = str(error)
        bar.update(1)
        return
    running[process.pid] = (cell, process)


def run_order(spec: ExperimentSpec, cell: Cell) -> tuple[int, int]:
    """Seed-major: every config at the first seed, then at the next. A grid completed over several
    sittings so stops after whole seeds, and the cells done so far pair up in the report."""
    return spec.seeds.index(cell.seed), cell.order


def _ready(grid: Grid, todo: list[Cell], running: dict, jobs: int) -> list[Cell]:
    """Cells to start now: up to the free job slots, offline cells only once their source is done."""
    ready: list[Cell] = []
    busy = {cell.key for cell, _ in running.values()} | {cell.key for cell in todo}
    for cell in todo:
        if len(running) + len(ready) >= jobs:
            break
        if cell.grid.kind == "offline" and cell.source_key in busy:
            continue
        if cell.grid.kind == "offline" and cell.source_key in grid.elsewhere:
            grid.elsewhere[cell.key] = None  # waits for a source another process is running
            todo.remove(cell)
            return _ready(grid, todo, running, jobs)
        if cell.grid.kind == "offline" and cell.source_key in grid.failed:
            grid.failed[cell.key] = f"its source cell {cell.source_key} failed"
            todo.remove(cell)
            return _ready(grid, todo, running, jobs)
        ready.append(cell)
    return ready


def _start(grid: Grid, cell: Cell) -> subprocess.Popen:
    argv = command(grid, cell)
    log = grid.log(cell)
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("ab") as handle:
        # each command on a line of its own, even after a killed cell's torn last line
        handle.write(f"{chr(10) if handle.tell() else ''}$ {' '.join(argv)}\n".encode())
        handle.flush()
        return subprocess.Popen(argv, stdout=handle, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env={**os.environ, **CHILD_ENV}, preexec_fn=die_with_parent)


def _reap(grid: Grid, running: dict[int, tuple[Cell, subprocess.Popen]], bar: tqdm) -> None:
    """Wait for one cell's process to exit, and finish it; meanwhile show each running cell's episode."""
    while True:
        pid, status = os.waitpid(-1, os.WNOHANG)
        if pid:
            break
        bar.set_postfix_str(" ".join(f"{cell.key} {_episodes(grid.run_dir(cell))}/{_planned(cell)}"
                                     for cell, _ in running.values()), refresh=True)
        time.sleep(PROGRESS_S)  # a display refresh, not a synchronisation: exits are polled above
    if pid not in running:
        return
    cell, process = running.pop(pid)
    process.returncode = os.waitstatus_to_exitcode(status)
    _finish(grid, cell, process.returncode, bar)


def _episodes(run_dir: Path) -> int:
    """Episodes a running cell has trained so far (its metrics.csv rows)."""
    try:
        with (run_dir / "metrics.csv").open("rb") as handle:
            return max(sum(1 for _ in handle) - 1, 0)
    except OSError:
        return 0


def _planned(cell: Cell) -> str:
    return str(cell.config.curriculum.episodes) if cell.config is not None else "?"


def _finish(grid: Grid, cell: Cell, code: int, bar: tqdm) -> None:
    if code == 0:
        try:
            collect(cell, grid.run_dir(cell), grid.result_dir(cell), keep_goals=grid.is_source(cell))
        except (OSError, ValueError, KeyError) as error:
            grid.failed[cell.key] = f"its result could not be collected ({error}); see {grid.log(cell)}"
    else:
        grid.failed[cell.key] = f"exit status {code}; see {grid.log(cell)}"
    bar.update(1)


def _stop(running: dict[int, tuple[Cell, subprocess.Popen]]) -> None:
    """Ctrl-C: the cells got it too (same process group); make sure they are gone."""
    for _, process in running.values():
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
