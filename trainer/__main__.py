"""``python -m trainer --run-dir RUN --run-id ID --port P --model-registry URL``: serve until SIGTERM.

On SIGINT/SIGTERM the trainer lets the trials still streaming finish (bounded), then
writes its final weights, stats and plot, and exits.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from pathlib import Path

import cogment

from mtasp.cogment_sdk import check_reachable, configure_logging, make_context, serve_registered
from mtasp.config.base import ConfigError, from_dict, read_file
from mtasp.config.run import RunConfig
from mtasp.errors import UserError
from mtasp.model_sync import publish_weights
from mtasp.training import TrainerCore
from trainer.service import TrainerService


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m trainer", description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", required=True, type=Path, help="the run folder (holds config.yaml)")
    parser.add_argument("--run-id", required=True, help="the run's id (prefix of its registry models)")
    parser.add_argument("--port", type=int, default=9004, help="the datalog port to serve on (default 9004)")
    parser.add_argument("--model-registry", required=True, metavar="URL",
                        help="where to publish the weights, e.g. grpc://127.0.0.1:9002")
    parser.add_argument("--drain-timeout", type=float, default=30.0, metavar="S",
                        help="on stop, how long to wait for trials still streaming (default 30 s)")
    parser.add_argument("--connect-timeout", type=float, default=30.0, metavar="S",
                        help="how long to wait for the model registry to answer (default 30 s)")
    parser.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    return parser.parse_args(argv)


async def serve(args: argparse.Namespace, config: RunConfig) -> None:
    await check_reachable(args.model_registry, "model registry", timeout_s=args.connect_timeout)
    context = make_context("mtasp-trainer")
    registry = await context.get_model_registry_v2(cogment.Endpoint(args.model_registry))

    async def publish(weights, announcement) -> None:
        await publish_weights(registry, args.run_id, weights, announcement)

    core = TrainerCore(config, args.run_dir, publish)
    service = TrainerService(core)
    service.register(context)

    async def stop() -> None:
        await service.drain(args.drain_timeout)

    try:
        await core.start()
        await serve_registered(context, args.port, on_stop=stop)
    finally:
        await core.close()


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    configure_logging(args.log_level)
    try:
        config = from_dict(RunConfig, read_file(args.run_dir / "config.yaml"))
        asyncio.run(serve(args, config))
    except (UserError, ConfigError, OSError) as error:
        print(f"trainer: error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
