"""``python -m environment --port P``: serve the MT-ASP environment until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import asyncio
import sys

from environment.service import EnvironmentService
from mtasp.cogment_sdk import configure_logging, make_context, serve_registered


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m environment", description=__doc__.splitlines()[0])
    parser.add_argument("--port", type=int, default=9001, help="the port to serve on (default 9001)")
    parser.add_argument("--workers", type=int, default=2,
                        help="threads that step the simulators (default 2)")
    parser.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    return parser.parse_args(argv)


async def serve(args: argparse.Namespace) -> None:
    context = make_context("mtasp-environment")
    service = EnvironmentService(args.workers)
    service.register(context)
    try:
        await serve_registered(context, args.port)
    finally:
        service.close()


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    configure_logging(args.log_level)
    try:
        asyncio.run(serve(args))
    except OSError as error:
        print(f"environment: error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
