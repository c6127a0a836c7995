"""Arguments shared by the run commands: which config (preset, file, ``--set`` overrides)."""

from __future__ import annotations

import argparse

from mtasp.config.run import RunConfig, load_run_config, preset_names


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--preset", help=f"a named config: {', '.join(preset_names())}")
    parser.add_argument("--config", metavar="FILE", help="a YAML config file (applied after the preset)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                        help="override one field, e.g. --set curriculum.n_teachers=4 (repeatable)")


def config_from_args(args: argparse.Namespace, extra_overrides: list[str] | None = None) -> RunConfig:
    return load_run_config(args.preset, args.config, [*args.overrides, *(extra_overrides or [])])
