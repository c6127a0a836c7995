"""``mtasp plot RUN_DIR``: (re)draw a run's success and coverage plot as RUN_DIR/plot.png."""

from __future__ import annotations

import argparse
from pathlib import Path

from mtasp.errors import UserError
from mtasp.run.plots import plot_run


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", type=Path, help="a run folder written by mtasp train")
    parser.add_argument("--out", type=Path, help="where to write the PNG (default RUN_DIR/plot.png)")


def run(args: argparse.Namespace) -> int:
    if not args.run_dir.is_dir():
        raise UserError(f"{args.run_dir} is not a folder")
    print(plot_run(args.run_dir, args.out))
    return 0
