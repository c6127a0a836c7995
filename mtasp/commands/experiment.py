"""``mtasp experiment run SPEC`` and ``mtasp experiment report RESULTS`` (docs/experiments.md).

``run`` runs every cell (config x seed) of a spec's grid that has no result yet, resumably
(:mod:`mtasp.experiment.runner`); ``report`` aggregates a results folder across seeds
(:mod:`mtasp.experiment.report`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from mtasp.errors import UserError

if TYPE_CHECKING:
    from mtasp.experiment.runner import Grid
    from mtasp.experiment.spec import Cell

SUBCOMMANDS = {"run": "run a spec's grid (resumable: finished cells are skipped, killed ones resumed)",
               "report": "tables (mean, 95% bootstrap CI) and plots of a results folder"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    run_parser = sub.add_parser("run", help=SUBCOMMANDS["run"], description=SUBCOMMANDS["run"])
    run_parser.add_argument("spec", type=Path, help="the experiment spec (YAML)")
    run_parser.add_argument("--results", type=Path, help="where finished cells' compact results go "
                            "(default: SPEC's folder/cells)")
    run_parser.add_argument("--work", type=Path, help="the cells' run folders, with checkpoints "
                            "(default: runs/experiments/NAME)")
    run_parser.add_argument("--jobs", type=int, default=1, help="cells at once, one core each (default 1)")
    run_parser.add_argument("--stack", action="store_true", help="run the MT-ASP cells through the Cogment "
                            "stack (mtasp train) instead of in process; baselines always run in process")
    run_parser.add_argument("--only", action="append", default=[], metavar="CONFIG",
                            help="run only this config (repeatable)")
    run_parser.add_argument("--dry-run", action="store_true", help="print each cell's state and command "
                            "(writes the cells' config files, runs nothing)")
    run_parser.add_argument("--start-for", type=float, metavar="HOURS",
                            help="start cells for this long only, then let the running ones finish and "
                            "stop: a sitting that ends between cells (a resumed driving cell is not bit "
                            "for bit the uninterrupted one once its buffers outgrow checkpoint.buffer_tail)")
    run_parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    report_parser = sub.add_parser("report", help=SUBCOMMANDS["report"], description=SUBCOMMANDS["report"])
    report_parser.add_argument("results", type=Path,
                               help="a results folder (RESULTS/CONFIG/seedK/summary.json)")
    report_parser.add_argument("--out", type=Path, help="where to write the report (default: RESULTS)")
    report_parser.add_argument("--compare", action="append", default=[], metavar="A:B",
                               help="also tabulate A - B (final success, AUC, final coverage), paired by "
                                    "seed; NAME.intern is config NAME's live intern (repeatable)")
    report_parser.add_argument("--against", action="append", default=[], metavar="NAME=FOLDER",
                               help="another results folder (a grid on the same seeds and evaluation "
                                    "goals), whose configs --compare names NAME/CONFIG (repeatable)")
    report_parser.add_argument("--spec", type=Path,
                               help="order configs as this spec does (default: RESULTS/../spec.yaml if "
                                    "there is one)")


def run(args: argparse.Namespace) -> int:
    if args.action == "report":
        from mtasp.experiment.report import write_report

        if not args.results.is_dir():
            raise UserError(f"{args.results} is not a folder")
        pairs = []
        for text in args.compare:
            a, sep, b = text.partition(":")
            if not sep or not a or not b:
                raise UserError(f"--compare {text!r}: expected A:B, two config names")
            pairs.append((a, b))
        against = {}
        for text in args.against:
            name, sep, folder = text.partition("=")
            if not sep or not name or "/" in name or not Path(folder).is_dir():
                raise UserError(f"--against {text!r}: expected NAME=FOLDER, a name without '/' and a "
                                "results folder")
            against[name] = Path(folder)
        print(write_report(args.results, args.out, pairs, _spec_order(args.spec, args.results), against))
        return 0
    return run_spec(args)


def _spec_order(spec: Path | None, results: Path) -> list[str] | None:
    """The config names of ``spec`` (or of the spec next to ``results``), in its order; None if none."""
    from mtasp.experiment.spec import load_spec

    if spec is None:
        beside = results.parent / "spec.yaml"
        if not beside.is_file():
            return None
        spec = beside
    return [grid.name for grid in load_spec(spec).configs]


def run_spec(args: argparse.Namespace) -> int:
    from mtasp.experiment.runner import Grid, run_grid
    from mtasp.experiment.spec import load_spec

    if args.jobs < 1:
        raise UserError(f"--jobs must be >= 1, got {args.jobs}")
    spec = load_spec(args.spec)
    if args.only:
        unknown = sorted(set(args.only) - {grid.name for grid in spec.configs})
        if unknown:
            raise UserError(f"--only {unknown[0]}: no such config in {args.spec}; configs: "
                            f"{', '.join(grid.name for grid in spec.configs)}")
    work = args.work or Path("runs/experiments") / spec.name
    grid = Grid(spec, args.results or args.spec.parent / "cells", work, stack=args.stack,
                only=tuple(args.only))
    if args.dry_run:
        for cell in grid.cells():
            print(f"{cell.key:28s} {_dry_run_line(grid, cell)}")
        return 0
    if args.start_for is not None and args.start_for < 0:
        raise UserError(f"--start-for must be >= 0 hours, got {args.start_for}")
    start_for_s = None if args.start_for is None else args.start_for * 3600
    code = run_grid(grid, args.jobs, progress=not args.no_progress, start_for_s=start_for_s)
    print(f"mtasp experiment: results in {grid.results}/; tables and plots: mtasp experiment report "
          f"{grid.results}", file=sys.stderr)
    return code


def _dry_run_line(grid: Grid, cell: Cell) -> str:
    """A cell's state and the command it would run (an offline cell waits for its source's goals)."""
    from mtasp.experiment.runner import command, source_cell

    if grid.done(cell):
        return "done"
    # A source still running (or killed) has a goals.jsonl too, but not all of its goals yet.
    if cell.grid.kind == "offline" and not grid.done(source_cell(grid, cell)):
        return f"waits for {cell.source_key}, then trains on its goals.jsonl"
    return f"to run  {' '.join(command(grid, cell))}"
