"""``mtasp config``: discover the run config (``show``) and check a config file (``validate``).

``mtasp config show [--preset P] [--config FILE] [--set K=V]`` prints every field of the
resulting :class:`~mtasp.config.run.RunConfig` as commented YAML: its value, type and
docstring (the output is itself a valid ``--config`` file). ``mtasp config validate FILE``
checks a file the way ``mtasp train --config FILE`` would, before any service starts.
"""

from __future__ import annotations

import argparse
import sys

from mtasp.commands.common import add_config_arguments, config_from_args, preset_help
from mtasp.config.describe import render_yaml
from mtasp.config.run import load_run_config


def add_arguments(parser: argparse.ArgumentParser) -> None:
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    show = actions.add_parser(
        "show",
        help="print every field with its value, type and docstring",
        description="Print the run config as commented YAML (a valid --config file).",
    )
    add_config_arguments(show)
    show.add_argument("--presets", action="store_true", help="list the presets and exit")
    validate = actions.add_parser(
        "validate",
        help="check a config file (types, ranges, unknown keys)",
        description="Check a YAML config file as `mtasp train --config FILE` would.",
    )
    validate.add_argument("file", metavar="FILE", help="the YAML (or JSON) config file")
    validate.add_argument("--preset", help="check the file applied over this preset")


def run(args: argparse.Namespace) -> int:
    if args.action == "validate":
        config = load_run_config(args.preset, args.file)
        c = config.curriculum
        print(
            f"{args.file}: valid (task {config.task}, {c.n_teachers} teacher(s) x {c.goals_per_teacher} "
            f"goals, {c.episodes} episodes, seed {config.seed})"
        )
        return 0
    if args.presets:
        print(preset_help())
        return 0
    config = config_from_args(args)
    source = " + ".join(
        part
        for part in (
            f"preset {args.preset}" if args.preset else "defaults",
            f"file {args.config}" if args.config else "",
            *(f"--set {o}" for o in args.overrides),
        )
        if part
    )
    sys.stdout.write(render_yaml(config, f"mtasp run config: {source}"))
    return 0

