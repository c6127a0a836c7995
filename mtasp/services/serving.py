"""Running an asyncio gRPC service until SIGINT/SIGTERM, bound to loopback by default."""

from __future__ import annotations

import asyncio
import os
import signal
from collections.abc import Awaitable, Callable

import grpc

# Services bind to loopback unless told otherwise (e.g. MTASP_BIND_HOST=0.0.0.0 in a container).
DEFAULT_BIND_HOST = "127.0.0.1"


def bind_host() -> str:
    return os.environ.get("MTASP_BIND_HOST", DEFAULT_BIND_HOST)


def add_port(server: grpc.aio.Server, port: int, host: str | None = None) -> int:
    """Bind ``server`` to ``host:port`` (port 0 picks a free one) and return the bound port."""
    address = f"{host or bind_host()}:{port}"
    bound = server.add_insecure_port(address)
    if bound == 0:
        raise OSError(f"cannot bind {address}: the port is taken or the host is not local")
    return bound


async def wait_for_stop_signal() -> None:
    """Return when the process receives SIGINT or SIGTERM."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        await stop.wait()
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


async def serve_until_signal(server: grpc.aio.Server,
                             on_stop: Callable[[], Awaitable[None]] | None = None,
                             grace_s: float = 2.0) -> None:
    """Start ``server``, wait for SIGINT/SIGTERM, run ``on_stop``, then stop the server."""
    await server.start()
    await wait_for_stop_signal()
    if on_stop is not None:
        await on_stop()
    await server.stop(grace_s)
