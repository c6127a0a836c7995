"""``python -m mtasp.app.trainer --run-dir RUN --run-id ID --port P --model-registry URL``: serve.

On SIGINT/SIGTERM the trainer lets the trials still streaming finish (bounded), then
writes its final weights, stats and plot, and exits. With ``--resume`` it continues a killed
run from ``RUN/checkpoint`` (docs/crash-safety.md). One trainer at a time writes a run
folder: it holds ``RUN/.trainer.lock`` while it runs (:mod:`mtasp.run.lock`).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
from collections.abc import Mapping
from pathlib import Path

import grpc

from mtasp.config.base import ConfigError, from_dict, read_file
from mtasp.config.run import RunConfig
from mtasp.errors import UserError, tell_parent
from mtasp.run import lock as run_lock
from mtasp.run.core import TrainerCore
from mtasp.sdk.context import (
    check_reachable,
    configure_logging,
    exit_service,
    make_context,
    model_registry,
    serve_registered,
)
from mtasp.sdk.model_sync import Announcement, already_published, publish_weights
from mtasp.trial.reports import TrialReport, publish_report

from .service import TrainerService

log = logging.getLogger("mtasp.trainer")
FATAL_ANNOUNCE_S = 10.0  # how long announcing a fatal error may take
FATAL_GRACE_S = 30.0     # how long a trainer that announced one waits to be stopped


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m mtasp.app.trainer", description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", required=True, type=Path, help="the run folder (holds config.yaml)")
    parser.add_argument("--run-id", required=True, help="the run's id (prefix of its registry models)")
    parser.add_argument("--port", type=int, default=9004, help="the datalog port to serve on (default 9004)")
    parser.add_argument("--model-registry", required=True, metavar="URL",
                        help="where to publish the weights, e.g. grpc://127.0.0.1:9002")
    parser.add_argument("--drain-timeout", type=float, default=30.0, metavar="S",
                        help="on stop, how long to wait for trials still streaming (default 30 s)")
    parser.add_argument("--connect-timeout", type=float, default=30.0, metavar="S",
                        help="how long to wait for the model registry to answer (default 30 s)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the killed run in --run-dir from its checkpoint")
    parser.add_argument("--lock-timeout", type=float, default=15.0, metavar="S",
                        help="how long to wait for a dying trainer of the same run to let go (default 15 s)")
    parser.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    return parser.parse_args(argv)


async def serve(args: argparse.Namespace, config: RunConfig) -> None:
    await check_reachable(args.model_registry, "model registry", timeout_s=args.connect_timeout)
    context = make_context("mtasp-trainer")
    registry = await model_registry(context, args.model_registry)

    check_again = args.resume  # the checkpoint's weights may be in the registry already

    async def publish(weights: Mapping[str, bytes], announcement: Announcement) -> None:
        nonlocal check_again
        if check_again:
            check_again = False
            present = await already_published(registry, args.run_id, weights, announcement.episode,
                                              archive=args.run_dir / "registry")
            weights = {agent: data for agent, data in weights.items() if agent not in present}
        # An error announcement is never archived: it may be the disk that failed, and a
        # resumed run must not find it there.
        await publish_weights(registry, args.run_id, weights, announcement,
                              store=config.checkpoint.store_versions and not announcement.error)

    async def report(trial_report: TrialReport) -> None:
        await publish_report(registry, args.run_id, trial_report)

    core = TrainerCore(config, args.run_dir, publish, report=report, resume=args.resume, run_id=args.run_id)
    fatal = StopOnError(core, args.run_dir)
    service = TrainerService(core, on_fatal=fatal.stop_run)
    service.register(context)

    async def stop() -> None:
        if not fatal.reason:
            await service.drain(args.drain_timeout)

    try:
        await core.start()
        await serve_registered(context, args.port, on_stop=stop, until=fatal.wait())
    finally:
        try:
            await core.close()
        except Exception:  # after a fatal error, its cause is what the user must read
            if not fatal.reason:
                raise
            log.exception("could not write the final stats and plot after the error")
    if fatal.reason:
        raise UserError(fatal.reason)


def describe(error: BaseException) -> str:
    """``error`` in one line: its type and message (a gRPC error: the call's status and details)."""
    if isinstance(error, grpc.aio.AioRpcError):
        return f"a call to the model registry failed ({error.code().name}): {error.details()}"
    return " ".join(f"{type(error).__name__}: {error}".split())


class StopOnError:
    """The first error that stops the trainer: announced to the launcher at once, then the trainer stops.

    The announcement is not archived (it may be the disk that failed) and names the cause,
    e.g. ``OSError: [Errno 28] No space left on device: 'RUN/goals.jsonl'``. The trainer then
    waits (at most :data:`FATAL_GRACE_S`) for ``mtasp train`` to stop it, so that the launcher,
    not a dead service, reports the cause; alone, it stops by itself.
    """

    def __init__(self, core: TrainerCore, run_dir: Path) -> None:
        self.core = core
        self.run_dir = run_dir
        self.reason = ""
        self._stopped = asyncio.Event()

    async def stop_run(self, error: BaseException) -> None:
        if self.reason:
            return
        self.reason = (f"the trainer stopped: {describe(error)}; fix that, then continue the "
                       f"run from its last checkpoint with: mtasp train --resume {self.run_dir}")
        try:
            await asyncio.wait_for(self.core.announce_error(self.reason), FATAL_ANNOUNCE_S)
        except Exception:  # the trainer stops anyway; its exit is the signal then
            log.exception("could not announce the error")
            self._stopped.set()
            return
        asyncio.get_running_loop().call_later(FATAL_GRACE_S, self._stopped.set)

    async def wait(self) -> None:
        await self._stopped.wait()


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    configure_logging(args.log_level)
    try:
        config = from_dict(RunConfig, read_file(args.run_dir / "config.yaml"))
        lock = run_lock.hold(args.run_dir, args.lock_timeout)
        try:
            asyncio.run(serve(args, config))
        finally:
            run_lock.release(lock)
    except (UserError, ConfigError, OSError) as error:
        print(f"trainer: error: {error}", file=sys.stderr)
        tell_parent(f"trainer: error: {error}")
        return 2
    return 0


if __name__ == "__main__":
    exit_service(main())
