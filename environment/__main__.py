"""``python -m mtasp.app.environment --port P``: serve the MT-ASP environment until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse

from mtasp.sdk.context import configure_logging, exit_service, make_context, run_service, serve_service

from .service import EnvironmentService


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m mtasp.app.environment",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--port", type=int, default=9001, help="the port to serve on (default 9001)")
    parser.add_argument("--workers", type=int, default=2,
                        help="threads that step the simulators (default 2)")
    parser.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    return parser.parse_args(argv)


async def serve(args: argparse.Namespace) -> None:
    await serve_service(make_context("mtasp-environment"), EnvironmentService(args.workers), args.port)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    configure_logging(args.log_level)
    return run_service("environment", serve(args))


if __name__ == "__main__":
    exit_service(main())
