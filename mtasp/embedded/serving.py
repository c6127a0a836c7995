"""Running an asyncio gRPC service until SIGINT/SIGTERM, bound to loopback by default."""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
from collections.abc import Awaitable, Callable, Iterable, Mapping
from typing import NoReturn

import grpc

from mtasp.errors import UserError

# Services bind to loopback unless told otherwise (e.g. MTASP_BIND_HOST=0.0.0.0 in a container).
DEFAULT_BIND_HOST = "127.0.0.1"


def bind_host() -> str:
    return os.environ.get("MTASP_BIND_HOST", DEFAULT_BIND_HOST)


# gRPC enables SO_REUSEPORT by default, which lets a second server silently share a taken port.
SERVER_OPTIONS: tuple[tuple[str, int], ...] = (("grpc.so_reuseport", 0),)

# A channel that waits for a server still starting (readiness probes): with gRPC's default
# reconnect backoff (1 s, then x1.6) a server up 1.2 s after the first try is seen at about
# 2.8 s; retrying every 100 ms sees it at once (measured in both cases).
PROBE_CHANNEL_OPTIONS: tuple[tuple[str, int], ...] = (
    ("grpc.initial_reconnect_backoff_ms", 100), ("grpc.min_reconnect_backoff_ms", 100),
    ("grpc.max_reconnect_backoff_ms", 100))


# The fd of a socket that holds this process's port until it binds it (mtasp.stack.processes).
RESERVED_FD_ENV = "MTASP_RESERVED_PORT_FD"


def release_reserved_port() -> None:
    """Close the socket that held our port for us (once, right before binding it), if any."""
    fd = os.environ.pop(RESERVED_FD_ENV, "")
    if fd.isdigit():
        with contextlib.suppress(OSError):  # already closed: nothing holds the port
            os.close(int(fd))


def add_port(server: grpc.aio.Server, port: int, host: str | None = None, option: str = "--port") -> int:
    """Bind ``server`` to ``host:port`` (port 0 picks a free one) and return the bound port.

    Create ``server`` with :data:`SERVER_OPTIONS` so that a taken port is an error; its
    message names the port and ``option``, the flag that chooses another.
    """
    address = f"{host or bind_host()}:{port}"
    release_reserved_port()
    try:
        bound = server.add_insecure_port(address)
    except RuntimeError as error:  # grpcio >= 1.6x raises instead of returning 0
        raise OSError(port_taken(address, option)) from error
    if bound == 0:
        raise OSError(port_taken(address, option))
    return bound


REFUSAL_DRAIN_S = 2.0  # how long a refused client stream's first message is waited for


async def refuse_stream(context: grpc.aio.ServicerContext, first_message: Callable[[], Awaitable[object]],
                        code: grpc.StatusCode, details: str) -> NoReturn:
    """Refuse a client-streaming call, but only once its first message (or half-close) is in.

    A grpc.aio client whose first write is still in flight when the status arrives reports
    INTERNAL "Internal error from Core" in place of that status, so a refusal sent before the
    write lands hides its reason. ``first_message`` reads one message (``context.read`` or the
    request iterator's ``__anext__``); it is waited for at most :data:`REFUSAL_DRAIN_S`.
    """
    with contextlib.suppress(TimeoutError, StopAsyncIteration, grpc.aio.AioRpcError):
        await asyncio.wait_for(first_message(), REFUSAL_DRAIN_S)
    await context.abort(code, details)
    raise AssertionError("grpc.aio's abort returned")  # it raises; this tells type checkers so


def port_taken(address: str, option: str) -> str:
    return (f"cannot serve on {address}: the port is taken (or the host is not local); "
            f"choose another with {option}")


_HEALTH_TASKS: set[asyncio.Task[None]] = set()


def add_health(server: grpc.aio.Server, services: Iterable[str] = ()) -> None:
    """Serve ``grpc.health.v1.Health`` on ``server`` (grpcio-health-checking): SERVING for the
    server as a whole ("") and for each of ``services`` (e.g. ``cogmentAPI.TrialLifecycleSP``).

    A server answers only once it accepts calls, so SERVING from the start is the truth; it is
    what compose healthchecks (``docker/healthcheck.py``) ask. Call it inside the event loop.
    """
    from grpc_health.v1 import health, health_pb2, health_pb2_grpc

    servicer = health.aio.HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(servicer, server)
    loop = asyncio.get_running_loop()
    for name in services:  # set() is a coroutine; it is done before the server's first call
        task = loop.create_task(servicer.set(name, health_pb2.HealthCheckResponse.SERVING))
        _HEALTH_TASKS.add(task)  # a reference until done, so that it is not collected half way
        task.add_done_callback(_HEALTH_TASKS.discard)


class StopSignal:
    """SIGINT/SIGTERM as an event. Install it *before* the server's first ``add_port``: gRPC
    listens from that call on, so a client that sees the port open may signal at once, and a
    signal before the handlers would kill the service instead of stopping it."""

    def __init__(self) -> None:
        self._event = asyncio.Event()
        self._loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._loop.add_signal_handler(sig, self._event.set)

    async def wait(self) -> None:
        """Return at the first SIGINT/SIGTERM; the default handlers are back afterwards."""
        try:
            await self._event.wait()
        finally:
            self.remove()

    def remove(self) -> None:
        """Give SIGINT/SIGTERM back to their default handlers (again: a no-op)."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._loop.remove_signal_handler(sig)


async def wait_for_stop_signal() -> None:
    """Return when the process receives SIGINT or SIGTERM."""
    await StopSignal().wait()


async def serve_until_signal(server: grpc.aio.Server, stop: StopSignal,
                             on_stop: Callable[[], Awaitable[None]] | None = None,
                             grace_s: float = 2.0,
                             on_started: Callable[[], None] | None = None) -> None:
    """Start ``server``, wait for ``stop`` (SIGINT/SIGTERM), run ``on_stop``, then stop the server.

    ``stop`` was installed before the server's ports were added (see :class:`StopSignal`).
    ``on_started`` runs once the server accepts calls (e.g. to report readiness).
    """
    await server.start()
    if on_started is not None:
        on_started()
    await stop.wait()
    if on_stop is not None:
        await on_stop()
    await server.stop(grace_s)


def parse_extensions(text: str, known: Mapping[str, str]) -> frozenset[str]:
    """``--mtasp_extensions`` of an embedded service: ``a,b`` or ``all`` -> the set of names.

    ``known`` maps each of the service's differences from the official one to its description;
    an unknown name is a :class:`~mtasp.errors.UserError` listing the known ones.
    """
    names = {name.strip() for name in text.split(",") if name.strip()}
    if names == {"all"}:
        return frozenset(known)
    unknown = sorted(names - set(known))
    if unknown:
        raise UserError(f"--mtasp_extensions: unknown {', '.join(unknown)}"
                        f" (known: all, {', '.join(known)})")
    return frozenset(names)
