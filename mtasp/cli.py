"""The ``mtasp`` command line.

Each subcommand lives in its own module, which exposes ``add_arguments(parser)`` and
``run(args) -> int``; this file only maps names to modules. User errors
(:class:`mtasp.errors.UserError`), and a Cogment SDK that is not installed, are printed in
one line, without a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from mtasp.errors import UserError
from mtasp.sdk.requirement import INSTALL_COMMAND, is_cogment_import_error

# subcommand -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "services": ("mtasp.commands.services", "run one of the embedded Cogment services"),
    "client": ("mtasp.commands.client", "talk to a Cogment directory, as `cogment client` does"),
    "train": ("mtasp.commands.train", "train MT-ASP on the Cogment stack (embedded by default)"),
    "eval": ("mtasp.commands.evaluate", "success rate on random goals of a run's saved weights"),
    "plot": ("mtasp.commands.plot", "draw a run's success and coverage plot (plot.png)"),
    "local": ("mtasp.commands.local", "run Algorithm 1 (or a baseline) in one process, without Cogment"),
    "experiment": ("mtasp.commands.experiment", "run a grid of configs x seeds (resumable) and report it"),
    "intern": ("mtasp.commands.intern", "attach a live intern (a client actor) to a running training run"),
    "config": ("mtasp.commands.config", "show the config fields of a preset, or check a config file"),
}


# The words of the command line being parsed: only the modules of the subcommands named
# there are imported, so `mtasp services orchestrator` does not pay for torch.
_words: frozenset[str] = frozenset()


def add_subcommands(parser: argparse.ArgumentParser, table: dict[str, tuple[str, str]],
                    dest: str, run_key: str) -> None:
    """Add one subcommand per ``table`` entry (name -> (module, help)); each module exposes
    ``add_arguments(parser)`` and ``run(args)``, stored in ``args.<run_key>``."""
    subparsers = parser.add_subparsers(dest=dest, required=True, metavar=dest.upper())
    for name, (module_name, help_text) in table.items():
        subparser = subparsers.add_parser(name, help=help_text, description=help_text)
        if name not in _words:
            continue  # not the chosen subcommand: its help line is all that is needed
        module = importlib.import_module(module_name)
        module.add_arguments(subparser)
        subparser.set_defaults(**{run_key: module.run})


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser for ``argv`` (default ``sys.argv[1:]``); subcommands not named in it are stubs."""
    global _words
    _words = frozenset(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="mtasp", description="MT-ASP: Multi-Teacher Asymmetric Self-Play, trained on Cogment.")
    add_subcommands(parser, COMMANDS, dest="command", run_key="_run")
    return parser


def main(argv: list[str] | None = None) -> int:
    words = sys.argv[1:] if argv is None else argv
    prog = " ".join(["mtasp", *[word for word in words if word in COMMANDS][:1]])
    try:
        args = build_parser(argv).parse_args(argv)
        return int(args._run(args) or 0)
    except UserError as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as error:
        if not is_cogment_import_error(error):
            raise
        print(f"{prog}: error: the Cogment SDK is not installed; install it without its stale pins: "
              f"{INSTALL_COMMAND}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
