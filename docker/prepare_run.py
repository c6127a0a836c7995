"""Prepare a run folder as ``mtasp train`` does, then become the given command (the trainer).

``python docker/prepare_run.py --run-dir RUN --run-id ID [--preset P] [--config F] [--set K=V] -- CMD ...``

In ``mtasp train`` one process writes ``RUN/config.yaml`` and ``RUN/run.json``, then starts
the services and the launcher. Under ``docker compose`` each of those is a container, and
the trainer, which reads ``config.yaml`` when it starts, starts before the launcher; so the
trainer's container prepares the folder first: the config is loaded as ``mtasp train`` loads
it (preset, then file, then ``--set``) and validated, both files are written atomically
(:func:`mtasp.commands.train.write_run_files`), and this process then ``exec``s ``CMD``
(same pid, so the container's stop signal reaches the trainer itself).

A run folder that already holds anything is refused: a new run never mixes with an old one;
unless the run is resumed (``MTASP_RESUME=1``, or ``--resume``): then the folder must hold that
run (same run id), it is checked as ``mtasp train --resume`` checks it (its own config.yaml
wins over the preset and config given), and ``--resume`` is added to the command (the trainer's).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from mtasp.commands.common import add_config_arguments, config_from_args
from mtasp.commands.train import ENDPOINT_FLAGS, prepare_resume, write_run_files
from mtasp.config.base import ConfigError
from mtasp.errors import UserError


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    """This script's own arguments, and the command after ``--`` (may be empty)."""
    own, command = (argv[:argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv else (argv, [])
    parser = argparse.ArgumentParser(prog="python docker/prepare_run.py", description=__doc__.splitlines()[0])
    add_config_arguments(parser)
    parser.add_argument("--run-dir", required=True, type=Path, help="the run folder to prepare")
    parser.add_argument("--run-id", required=True, help="the run's id (the trainer's and launcher's)")
    parser.add_argument("--resume", action="store_true", default=_resume_from_environment(),
                        help="continue the run in --run-dir (default: MTASP_RESUME=1)")
    return parser.parse_args(own), command


def _resume_from_environment() -> bool:
    return os.environ.get("MTASP_RESUME", "").strip().lower() in ("1", "true", "yes", "on")


def check_writable(run_dir: Path) -> None:
    """A runs folder this uid cannot write to (a host bind mount) gets a clear error, not a traceback."""
    parent = next(path for path in (run_dir, *run_dir.parents) if path.exists())
    if not os.access(parent, os.W_OK):
        raise UserError(f"{parent} is not writable by uid {os.getuid()}: run the services as its owner"
                        f" (MTASP_USER=$(id -u):$(id -g) under docker compose) or make it writable")


def resume(args: argparse.Namespace) -> None:
    """Check the run folder holds the run ``args.run_id`` and can be resumed (as ``mtasp train --resume``)."""
    blank = argparse.Namespace(preset=None, config=None, overrides=None, run_dir=None, run_id=None,
                               from_goals=None, overwrite=False, resume=args.run_dir, cogment=None,
                               seed=None, track=None,
                               **{name: None for name in ENDPOINT_FLAGS})
    _, _, run_id = prepare_resume(blank)
    if run_id != args.run_id:
        raise UserError(f"{args.run_dir} holds run {run_id!r}, not {args.run_id!r}: resume it under its own"
                        f" name (MTASP_RUN={run_id})")


def prepare(args: argparse.Namespace) -> None:
    """Validate the config, refuse a used run folder, write ``config.yaml`` and ``run.json``."""
    config = config_from_args(args)
    run_dir: Path = args.run_dir
    check_writable(run_dir)
    if run_dir.is_dir() and any(run_dir.iterdir()):
        raise UserError(f"run folder {run_dir} is not empty (it holds an earlier run): resume it"
                        f" (MTASP_RESUME=1 under docker compose), choose another run name"
                        f" (MTASP_RUN=...) or delete that folder")
    run_dir.mkdir(parents=True, exist_ok=True)
    write_run_files(run_dir, config, args.run_id)


def main(argv: list[str] | None = None) -> int:
    args, command = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        if args.resume:
            resume(args)
            command = [*command, "--resume"] if command else command
        else:
            prepare(args)
    except (UserError, ConfigError, OSError) as error:
        print(f"prepare_run: error: {error}", file=sys.stderr)
        return 2
    if not args.resume:
        print(f"prepare_run: wrote {args.run_dir}/config.yaml and run.json (run id {args.run_id})",
              file=sys.stderr, flush=True)
    if command:
        os.execvp(command[0], command)
    return 0


if __name__ == "__main__":
    sys.exit(main())
