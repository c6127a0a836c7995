"""What every benchmark script shares: its ``--json FILE`` output and the simulator step flags.

Scripts run as ``python benchmarks/NAME.py`` (this folder is then first on ``sys.path``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def write_json(path: str | Path | None, document: object) -> None:
    """Write ``document`` to ``path`` as indented JSON, or nothing when ``--json`` was not given."""
    if path:
        Path(path).write_text(json.dumps(document, indent=2) + "\n")


def step_parser(description: str, tasks: list[str]) -> argparse.ArgumentParser:
    """The flags of the simulator step benchmarks: ``--steps``, ``--repeats``, ``--tasks``, ``--json``."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--steps", type=int, default=1000, help="steps per timed round")
    parser.add_argument("--repeats", type=int, default=5, help="rounds per variant (the median is kept)")
    parser.add_argument("--tasks", nargs="+", default=tasks)
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    return parser


def step_args(parser: argparse.ArgumentParser) -> argparse.Namespace:
    """Parse :func:`step_parser`'s flags, refusing rounds of no steps."""
    args = parser.parse_args()
    if args.steps < 1 or args.repeats < 1:
        parser.error("--steps and --repeats must be >= 1")
    return args
