"""``python -m mtasp.app.actors --port P --model-registry URL``: serve the MT-ASP actors until SIGTERM."""

from __future__ import annotations

import argparse

import torch

from mtasp.learning.allocator import keep_freed_memory
from mtasp.sdk.context import (
    configure_logging,
    exit_service,
    make_context,
    model_registry,
    run_service,
    serve_service,
)

from .service import ActorService


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m mtasp.app.actors", description=__doc__.splitlines()[0])
    parser.add_argument("--port", type=int, default=9003, help="the port to serve on (default 9003)")
    parser.add_argument("--model-registry", required=True, metavar="URL",
                        help="the model registry the actors follow, e.g. grpc://127.0.0.1:9002")
    parser.add_argument("--workers", type=int, default=2, help="policy inference threads (default 2)")
    parser.add_argument("--wait-timeout", type=float, default=120.0, metavar="S",
                        help="how long a trial waits for the weights it needs (default 120 s)")
    parser.add_argument("--batch-window-ms", type=float, default=2.0, metavar="MS",
                        help="how long an action waits for other trials' to share a forward pass (default 2)")
    parser.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    return parser.parse_args(argv)


async def serve(args: argparse.Namespace) -> None:
    context = make_context("mtasp-actors")
    registry = await model_registry(context, args.model_registry)
    await serve_service(context, ActorService(registry, args.workers, args.wait_timeout,
                                                 args.batch_window_ms / 1000), args.port)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    configure_logging(args.log_level)
    # Small batches: intra-op threads would only contend with the other trials' threads.
    torch.set_num_threads(1)
    keep_freed_memory()  # batched inference: see mtasp/learning/allocator.py
    return run_service("actors", serve(args))


if __name__ == "__main__":
    exit_service(main())
