"""Small helpers around the Cogment Python SDK shared by the environment, actor and trainer services.

* :func:`serve_registered` runs ``context.serve_all_registered`` bound to
  :func:`mtasp.embedded.serving.bind_host` (loopback by default). SDK 2.10 binds
  ``[::]`` unconditionally, with gRPC's ``SO_REUSEPORT`` on (a second service on a taken port
  would share it); its server factory is swapped for one that honours the host and
  refuses a taken port, naming it and ``--port``.
  That patch (and the stop of ``Context._grpc_server``) relies on private internals of
  SDK 2.10.1, so importing this module with any other SDK is a :class:`UserError`
  (:func:`check_sdk_version`).
  With ``COGMENT_DIRECTORY_ENDPOINT`` set, the SDK registers what it serves in that
  Directory, at the bound host (:func:`registration_host`).
  It serves until SIGINT/SIGTERM, then calls ``on_stop`` (e.g. the trainer writing its
  results) before the server goes down.
* :func:`serve_service` registers a service object on a context, serves it, and closes it;
  :func:`run_service` is a service's ``main``: it runs that to its end and reports an
  ``OSError`` (a port taken) in one line, exit status 2.
* :class:`Offload` runs blocking work (simulator steps, torch inference) on a thread pool,
  so that one trial's computation never stalls the event loop that serves the others.
"""

from __future__ import annotations

import asyncio
import logging
import os
import sys
import threading
import time
from collections.abc import Awaitable, Callable, Coroutine
from concurrent.futures import ThreadPoolExecutor
from typing import Any, NoReturn, TypeVar

import cogment
import cogment.context as cogment_context
import grpc

from mtasp.embedded.serving import (
    PROBE_CHANNEL_OPTIONS,
    SERVER_OPTIONS,
    add_health,
    add_port,
    bind_host,
    wait_for_stop_signal,
)
from mtasp.errors import UserError
from mtasp.sdk.requirement import COGMENT_VERSION, INSTALL_COMMAND

T = TypeVar("T")
log = logging.getLogger("mtasp.sdk")


def configure_logging(level: str = "info") -> None:
    """One log format for every service (stderr; the launcher keeps stdout for progress)."""
    logging.basicConfig(level=getattr(logging, level.upper()), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    # The SDK logs every trial start and end at INFO: keep it for warnings and worse.
    logging.getLogger("cogment.sdk").setLevel(max(logging.WARNING, logging.getLogger().level))


SUPPORTED_SDK = COGMENT_VERSION  # the SDK whose private internals are patched below (mtasp.sdk.requirement)


def check_sdk_version(version: str) -> None:
    """Refuse an SDK other than :data:`SUPPORTED_SDK`: what is patched here may not exist there."""
    if version != SUPPORTED_SDK:
        raise UserError(f"cogment SDK {version} is installed, but MT-ASP patches private internals of "
                        f"{SUPPORTED_SDK} (cogment.context._make_server, Context._grpc_server); install "
                        f"that one: {INSTALL_COMMAND}")


def _make_bound_server(served_endpoint: cogment.ServedEndpoint) -> tuple[grpc.aio.Server, int]:
    """The SDK's server factory, bound to :func:`bind_host` instead of every interface."""
    if served_endpoint.using_ssl():
        raise NotImplementedError("TLS endpoints are not supported by the MT-ASP services")
    server = grpc.aio.server(options=SERVER_OPTIONS)  # a taken port is refused, not shared
    add_health(server)  # grpc.health.v1 for the compose healthchecks (docker/healthcheck.py)
    return server, add_port(server, served_endpoint.port, option="--port")


check_sdk_version(cogment.__version__)
cogment_context._make_server = _make_bound_server


def registration_host() -> str | None:
    """The host our services register in a Directory (``COGMENT_DIRECTORY_ENDPOINT``): the one
    they are bound to, or, bound to every interface, the SDK's guess of this machine's address."""
    host = bind_host()
    return None if host in ("0.0.0.0", "::", "") else host


def make_context(user_id: str) -> cogment.Context:
    from mtasp.spec import cog_settings

    return cogment.Context(user_id=user_id, cog_settings=cog_settings)


async def serve_registered(context: cogment.Context, port: int,
                           on_stop: Callable[[], Awaitable[None]] | None = None,
                           until: Awaitable[object] | None = None) -> None:
    """Serve what ``context`` has registered until SIGINT/SIGTERM (or ``until`` is done), then
    ``on_stop`` and stop.

    A server that fails (e.g. its port is taken) raises here, with the SDK's error.
    """
    serving = asyncio.create_task(context.serve_all_registered(
        cogment.ServedEndpoint(port=port), directory_registration_host=registration_host()))
    stop = asyncio.create_task(_first(wait_for_stop_signal(), until))
    try:
        await asyncio.wait({serving, stop}, return_when=asyncio.FIRST_COMPLETED)
        if serving.done():
            serving.result()
            return
        log.info("stopping")
        if on_stop is not None:
            await on_stop()
    finally:
        stop.cancel()
        if context._grpc_server is not None:
            await context._grpc_server.stop(2.0)
        serving.cancel()
        await asyncio.gather(serving, stop, return_exceptions=True)


async def _first(*awaitables: Awaitable[object] | None) -> None:
    """Return when the first of ``awaitables`` (``None`` ones left out) is done; cancel the others."""
    tasks = [asyncio.ensure_future(a) for a in awaitables if a is not None]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)


async def serve_service(context: cogment.Context, service: Any, port: int) -> None:
    """``service.register(context)``, serve it with :func:`serve_registered`, then ``service.close()``."""
    service.register(context)
    try:
        await serve_registered(context, port)
    finally:
        service.close()


def run_service(name: str, serving: Coroutine[Any, Any, None]) -> int:
    """Run the coroutine ``serving`` to its end; the exit status: 0, or 2 after an ``OSError``."""
    try:
        asyncio.run(serving)
    except OSError as error:
        print(f"{name}: error: {error}", file=sys.stderr)
        return 2
    return 0


THREAD_JOIN_S = 5.0  # how long exit_service waits for each worker thread before the slow exit


def exit_service(code: int) -> NoReturn:
    """End a service process that has stopped cleanly, without the interpreter's teardown.

    With torch loaded, Python's teardown (freeing every module; torch's and dynamo's exit
    handlers) takes 0.5-1 s, most of a stop tier's time (``RUN/timings.json``). By the time a
    service's ``main`` returns, everything it writes is closed and synced (the trainer's results,
    TensorBoard, a tracker's run), so what is left is done here: the worker threads finish
    (joined, as the interpreter's exit would), the logs and the standard streams are flushed.
    A thread still alive after :data:`THREAD_JOIN_S` gets the interpreter's own exit instead.
    """
    for thread in threading.enumerate():
        if thread is not threading.current_thread() and not thread.daemon:
            thread.join(THREAD_JOIN_S)
            if thread.is_alive():
                # Busy, or the idle worker of a thread pool never shut down (only the interpreter's
                # exit wakes those): its exit joins them properly, however long that takes.
                sys.exit(code)
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


class Offload:
    """A thread pool for blocking calls made from async Cogment implementations."""

    def __init__(self, workers: int, name: str) -> None:
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix=name)

    async def __call__(self, function: Callable[..., T], *args: Any) -> T:
        return await asyncio.get_running_loop().run_in_executor(self._pool, function, *args)

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


async def model_registry(context: cogment.Context, url: str, timeout_s: float = 60.0) -> Any:
    """The SDK's model registry at ``url``; for ``cogment://discover``, once the context's
    directory lists one (a registry starting alongside registers a moment after serving)."""
    from cogment.directory import ServiceType

    directory = context.get_context_directory()
    if url.startswith("cogment://discover") and directory is not None:
        deadline = time.monotonic() + timeout_s
        while not await directory.inquire_by_type(ServiceType.MODEL_REG, {}):
            if time.monotonic() > deadline:
                raise UserError(f"no model registry registered in the directory within {timeout_s:.0f} s")
            await asyncio.sleep(0.2)  # polling the directory, bounded by the deadline
    return await context.get_model_registry_v2(cogment.Endpoint(url))


async def check_reachable(url: str, what: str, timeout_s: float = 10.0) -> None:
    """Raise :class:`~mtasp.errors.UserError` unless a gRPC server answers at ``url`` in time.

    For a ``cogment://discover`` URL, the Directory the SDK asks (``COGMENT_DIRECTORY_ENDPOINT``)
    is what must answer; the service itself is found when first used.
    """
    if url.startswith("cogment://discover"):
        directory = os.environ.get("COGMENT_DIRECTORY_ENDPOINT", "")
        if not directory:
            raise UserError(f"{what} endpoint {url!r} needs a directory: set COGMENT_DIRECTORY_ENDPOINT")
        url, what = directory, f"directory (to discover the {what})"
    if not url.startswith("grpc://"):
        raise UserError(f"{what} endpoint {url!r}: expected grpc://host:port")
    address = url.removeprefix("grpc://")
    async with grpc.aio.insecure_channel(address, options=PROBE_CHANNEL_OPTIONS) as channel:
        try:
            await asyncio.wait_for(channel.channel_ready(), timeout_s)
        except TimeoutError:
            raise UserError(f"cannot reach the {what} at {url} "
                            f"(no answer within {timeout_s:.0f} s)") from None
