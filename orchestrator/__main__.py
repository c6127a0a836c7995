"""``python -m mtasp.app.orchestrator``: run a training run's trials against running services.

Reads ``RUN/config.yaml``; writes ``RUN/launcher_stats.json`` at the end (also after an
error or Ctrl-C). Exit status: 0 done, 2 a user error (printed in one line), 130 Ctrl-C.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import sys
from pathlib import Path

from mtasp.atomic import atomic_write
from mtasp.config.base import ConfigError, from_dict, read_file
from mtasp.config.run import RunConfig
from mtasp.errors import UserError

from .launcher import Launcher
from .trials import Endpoints

STATS_FILE = "launcher_stats.json"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m mtasp.app.orchestrator",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", required=True, type=Path, help="the run folder (holds config.yaml)")
    parser.add_argument("--run-id", required=True, help="the run's id, as given to the trainer")
    for name, what in (("orchestrator", "the Cogment orchestrator's lifecycle endpoint"),
                       ("model-registry", "the model registry"), ("environment", "the environment service"),
                       ("actors", "the actor service"), ("datalog", "the trainer's datalog endpoint")):
        parser.add_argument(f"--{name}", required=True, metavar="URL", help=f"{what}, grpc://host:port")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        config = from_dict(RunConfig, read_file(args.run_dir / "config.yaml"))
    except ConfigError as error:
        print(f"launcher: error: {error}", file=sys.stderr)
        return 2
    endpoints = Endpoints(orchestrator=args.orchestrator, model_registry=args.model_registry,
                          environment=args.environment, actors=args.actors, datalog=args.datalog)
    launcher = Launcher(config, args.run_id, endpoints, progress=not args.no_progress, run_dir=args.run_dir)
    code = 0
    try:
        asyncio.run(launcher.run())
    except UserError as error:
        print(f"launcher: error: {error}", file=sys.stderr)
        code = 2
    except KeyboardInterrupt:
        print("launcher: interrupted; the trials in flight were terminated", file=sys.stderr)
        code = 130
    finally:
        stats = launcher.stats.to_dict()
        atomic_write(args.run_dir / STATS_FILE, (json.dumps(stats, indent=2) + "\n").encode())
    return code


if __name__ == "__main__":
    sys.exit(main())
