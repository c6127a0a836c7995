"""Prepare a run folder as ``mtasp train`` does, then become the given command (the trainer).

``python docker/prepare_run.py --run-dir RUN --run-id ID [--preset P] [--config F] [--set K=V] -- CMD ...``

In ``mtasp train`` one process writes ``RUN/config.yaml`` and ``RUN/run.json``, then starts
the services and the launcher. Under ``docker compose`` each of those is a container, and
the trainer, which reads ``config.yaml`` when it starts, starts before the launcher; so the
trainer's container prepares the folder first: the config is loaded as ``mtasp train`` loads
it (preset, then file, then ``--set``) and validated, both files are written atomically
(:func:`mtasp.commands.train.write_run_files`), and this process then ``exec``s ``CMD``
(same pid, so the container's stop signal reaches the trainer itself).

A run folder that already holds anything is refused: a new run never mixes with an old one.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from mtasp.commands.common import add_config_arguments, config_from_args
from mtasp.commands.train import write_run_files
from mtasp.errors import UserError


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    """This script's own arguments, and the command after ``--`` (may be empty)."""
    own, command = (argv[:argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv else (argv, [])
    parser = argparse.ArgumentParser(prog="python docker/prepare_run.py", description=__doc__.splitlines()[0])
    add_config_arguments(parser)
    parser.add_argument("--run-dir", required=True, type=Path, help="the run folder to prepare")
    parser.add_argument("--run-id", required=True, help="the run's id (the trainer's and launcher's)")
    return parser.parse_args(own), command


def prepare(args: argparse.Namespace) -> None:
    """Validate the config, refuse a used run folder, write ``config.yaml`` and ``run.json``."""
    config = config_from_args(args)
    run_dir: Path = args.run_dir
    if run_dir.is_dir() and any(run_dir.iterdir()):
        raise UserError(f"run folder {run_dir} is not empty (it holds an earlier run): choose another "
                        f"run name (MTASP_RUN=... under docker compose) or delete that folder")
    run_dir.mkdir(parents=True, exist_ok=True)
    write_run_files(run_dir, config, args.run_id)


def main(argv: list[str] | None = None) -> int:
    args, command = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        prepare(args)
    except (UserError, OSError) as error:
        print(f"prepare_run: error: {error}", file=sys.stderr)
        return 2
    print(f"prepare_run: wrote {args.run_dir}/config.yaml and run.json (run id {args.run_id})",
          file=sys.stderr, flush=True)
    if command:
        os.execvp(command[0], command)
    return 0


if __name__ == "__main__":
    sys.exit(main())
