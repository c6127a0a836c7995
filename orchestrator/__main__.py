"""``python -m mtasp.app.orchestrator``: run a training run's trials against running services.

Reads ``RUN/config.yaml``; writes ``RUN/launcher_stats.json`` after every episode and at the
end (also after an error, Ctrl-C or SIGTERM). A resumed run's launcher carries the counts of
the sessions before it on (:meth:`LaunchStats.from_dict`). SIGTERM is taken as Ctrl-C (the
trials in flight are terminated). Exit status: 0 done, 2 a user error (printed in one
line), 130 Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import sys
from pathlib import Path

from mtasp.config.base import ConfigError, from_dict, read_file
from mtasp.config.run import RunConfig
from mtasp.errors import UserError
from mtasp.stack.processes import stop_on_sigint_or_sigterm

from .launcher import STATS_FILE, Launcher, LaunchStats
from .trials import Endpoints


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
    parser.add_argument("--services-starting", type=float, default=0.0, metavar="S",
                        help="the services were just started: wait up to S s for them to answer "
                             "(default: launcher.connect_timeout_s)")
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
    try:
        launcher = Launcher(config, args.run_id, endpoints, progress=not args.no_progress,
                            run_dir=args.run_dir, services_starting_s=args.services_starting)
        launcher.stats = previous_stats(args.run_dir / STATS_FILE)
    except UserError as error:  # e.g. an offline.goals that is not a goal dataset
        print(f"launcher: error: {error}", file=sys.stderr)
        return 2
    stop_on_sigint_or_sigterm()  # the supervisor stops it with SIGINT; timeout, systemd with SIGTERM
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
        try:
            launcher.save_stats()
        except OSError as error:  # e.g. a full disk: the run's other files say what happened
            print(f"launcher: error: cannot write {STATS_FILE}: {error}", file=sys.stderr)
    return code


def previous_stats(path: Path) -> LaunchStats:
    """The stats of the launcher sessions before this one (a resumed run), or fresh ones."""
    try:
        return LaunchStats.from_dict(json.loads(path.read_text()))
    except FileNotFoundError:
        return LaunchStats()
    except (ValueError, TypeError, KeyError) as error:
        raise UserError(f"{path} is damaged ({error}); remove it to start its counts again") from None


if __name__ == "__main__":
    sys.exit(main())
