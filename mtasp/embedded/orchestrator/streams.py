"""One writer per gRPC stream: messages are queued without awaiting and written in order.

grpc.aio allows one pending write per stream; the queue lets the (synchronous) trial state
machine send from any handler, keeps the order of sends, and never blocks the event loop.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from typing import Any

import grpc
from cogment.api import common_pb2

log = logging.getLogger("mtasp.orchestrator")

NORMAL = common_pb2.NORMAL
HEARTBEAT = common_pb2.HEARTBEAT
LAST = common_pb2.LAST
LAST_ACK = common_pb2.LAST_ACK
END = common_pb2.END

_CLOSE = object()
# What a write raises when the peer went away: the call failed, or it is already over.
PEER_GONE = (grpc.aio.AioRpcError, grpc.aio.UsageError, asyncio.InvalidStateError)


def rpc_reason(error: grpc.aio.AioRpcError) -> str:
    """How a failed call is reported: ``CODE: details``."""
    return f"{error.code().name}: {error.details()}"


class Outbox:
    """An ordered, non-blocking sender over ``write``; ``close()`` half-closes after the queue."""

    def __init__(self, name: str, write: Callable[[Any], Awaitable[Any]],
                 done_writing: Callable[[], Awaitable[Any]] | None = None,
                 on_failure: Callable[[str], None] | None = None) -> None:
        self.name = name
        self._write = write
        self._done_writing = done_writing
        self._on_failure = on_failure
        self._queue: asyncio.Queue[Any] = asyncio.Queue()
        self._closing = False
        self.broken = False
        self._task = asyncio.get_running_loop().create_task(self._run(), name=f"outbox {name}")

    def send(self, message: Any) -> None:
        """Queue ``message``; ignored once the stream is closing or broken."""
        if not self._closing and not self.broken:
            self._queue.put_nowait(message)

    def close(self) -> None:
        """Write what is queued, then half-close the stream."""
        if not self._closing:
            self._closing = True
            self._queue.put_nowait(_CLOSE)

    async def wait_closed(self, timeout: float) -> bool:
        """Wait until everything queued is written (or the stream broke); False on timeout."""
        try:
            await asyncio.wait_for(asyncio.shield(self._task), timeout)
        except TimeoutError:
            return False
        return True

    def cancel(self) -> None:
        self._task.cancel()

    async def _run(self) -> None:
        queue = self._queue
        while True:
            message = await queue.get()
            try:
                if message is _CLOSE:
                    if self._done_writing is not None:
                        await self._done_writing()
                    return
                await self._write(message)
            except PEER_GONE as error:
                self._broke(rpc_reason(error) if isinstance(error, grpc.aio.AioRpcError) else repr(error))
                return
            except Exception as error:  # a bug or an SDK surprise: loud, and the stream still breaks
                log.exception("stream %s: unexpected error while writing", self.name)
                self._broke(repr(error))
                return

    def _broke(self, reason: str) -> None:
        self.broken = True
        log.debug("stream %s: write failed: %s", self.name, reason)
        if self._on_failure is not None:
            self._on_failure(f"write failed: {reason}")


# The RunTrial streams to actors and to the environment share these steps; ``input_type`` is
# the stream's input message (``ActorRunTrialInput`` or ``EnvRunTrialInput``).

async def read_init_output(read: Callable[[], Awaitable[Any]], outbox: Outbox, input_type: type,
                           init_error: Callable[[str], Exception],
                           unexpected: Callable[[Any], str]) -> None:
    """Read up to the peer's ``init_output``, answering heartbeats; raise ``init_error`` on
    end of stream or (with ``unexpected(data)`` as the reason) on anything else."""
    while True:
        data = await read()
        if data is grpc.aio.EOF:
            raise init_error("end of stream before init data")
        if data.state == HEARTBEAT:
            outbox.send(input_type(state=HEARTBEAT))
        elif data.state == NORMAL and data.HasField("init_output"):
            return
        else:
            raise init_error(unexpected(data))


def addressed_message(input_type: type, message: common_pb2.Message, tick_id: int,
                      receiver_name: str) -> Any:
    """``message`` as a NORMAL ``input_type`` for ``receiver_name`` at ``tick_id``."""
    out = input_type(state=NORMAL)
    out.message.CopyFrom(message)
    out.message.tick_id = tick_id
    out.message.receiver_name = receiver_name
    return out


def send_end(outbox: Outbox, input_type: type, details: str) -> None:
    """Queue END (with ``details`` if any) and the half-close."""
    message = input_type(state=END)
    if details:
        message.details = details
    outbox.send(message)
    outbox.close()
