"""Arguments shared by the run commands: which config (preset, file, ``--set`` overrides, ``--seed``).

``mtasp train`` uses :func:`add_config_arguments` and :func:`config_from_args`; ``mtasp
local`` is meant to take the same ones, so that both commands read a config the same way.
"""

from __future__ import annotations

import argparse

from mtasp.config.run import PRESET_DIR, RunConfig, load_run_config, preset_names


def preset_description(name: str) -> str:
    """The first comment line of a preset's file (what it is for), or ''."""
    for line in (PRESET_DIR / f"{name}.yaml").read_text().splitlines():
        if line.startswith("#"):
            return line.lstrip("# ").strip()
        if line.strip():
            break
    return ""


def preset_help() -> str:
    """The presets, one a line with what each is for (for ``--help`` epilogs)."""
    lines = ["presets (--preset NAME; every field: mtasp config show --preset NAME):"]
    names = preset_names()
    width = max(map(len, names), default=0)
    lines += [f"  {name:<{width}} {preset_description(name)}" for name in names]
    return "\n".join(lines)


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """``--preset``, ``--config``, ``--set`` and ``--seed`` (the parser's epilog lists the presets)."""
    parser.add_argument("--preset", metavar="NAME",
                        help=f"a named config: {', '.join(preset_names())} (default: the built-in defaults)")
    parser.add_argument("--config", metavar="FILE", help="a YAML config file (applied after the preset)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                        help="override one field, e.g. --set curriculum.n_teachers=4 (repeatable; "
                             "the keys: mtasp config show)")
    parser.add_argument("--seed", type=int, help="the run's seed (the same as --set seed=N; applied last)")
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.epilog = "\n\n".join(part for part in (parser.epilog, preset_help()) if part)


def config_overrides(args: argparse.Namespace, extra_overrides: list[str] | None = None) -> list[str]:
    """The ``--set`` overrides of ``args``, then ``extra_overrides``, then ``--seed``."""
    seed = [f"seed={args.seed}"] if getattr(args, "seed", None) is not None else []
    return [*args.overrides, *(extra_overrides or []), *seed]


def config_from_args(args: argparse.Namespace, extra_overrides: list[str] | None = None) -> RunConfig:
    return load_run_config(args.preset, args.config, config_overrides(args, extra_overrides))
