"""The orchestrator's end of ``EnvironmentSP.RunTrial`` for one trial."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING, Any

import grpc
from cogment.api import common_pb2, environment_pb2, environment_pb2_grpc

from mtasp.embedded.orchestrator.streams import (
    END,
    HEARTBEAT,
    LAST,
    LAST_ACK,
    NORMAL,
    PEER_GONE,
    Outbox,
    addressed_message,
    read_init_output,
    rpc_reason,
    send_end,
)

if TYPE_CHECKING:
    from mtasp.embedded.orchestrator.trial import Trial

log = logging.getLogger("mtasp.orchestrator")

EnvInput = environment_pb2.EnvRunTrialInput
_LAST_MESSAGE = EnvInput(state=LAST)


class EnvironmentInitError(Exception):
    """The environment stream failed before ``init_output``."""


def _unexpected_before_init(reply: environment_pb2.EnvRunTrialOutput) -> str:
    return (f"unexpected [{reply.WhichOneof('data')}] in state "
            f"[{common_pb2.CommunicationState.Name(reply.state)}] before init")


class EnvironmentLink:
    """Opens the environment stream, reads it into the trial, and writes the trial's sends."""

    def __init__(self, trial: Trial, channel: grpc.aio.Channel) -> None:
        self.trial = trial
        self.name = trial.params.environment.name
        self._stub = environment_pb2_grpc.EnvironmentSPStub(channel)
        self._call: grpc.aio.StreamStreamCall | None = None
        self.outbox: Outbox | None = None
        self.last_received = False  # LAST went either way: the next observation set is final
        self.last_ack = asyncio.Event()
        self.initialised = False
        self.ended = False

    async def run(self, init_done: asyncio.Future[None]) -> None:
        """Initialise, then feed everything the environment sends to the trial until EOF."""
        try:
            call = await self._initialise()
        except (*PEER_GONE, EnvironmentInitError) as error:  # gone, EOF, protocol errors: "no env"
            self._init_failed(init_done, str(error))
            return
        except Exception as error:  # a bug or an SDK surprise: loud, and still no environment
            log.exception("trial %s: unexpected error while initialising environment [%s]",
                          self.trial.id, self.name)
            self._init_failed(init_done, repr(error))
            return
        self.initialised = True
        init_done.set_result(None)
        try:
            await self._read_loop(call.read)
        except grpc.aio.AioRpcError as error:
            self._stream_lost(rpc_reason(error))
        except asyncio.CancelledError:
            raise
        else:
            self._stream_lost("end of stream")

    @staticmethod
    def _init_failed(init_done: asyncio.Future[None], reason: str) -> None:
        if not init_done.done():
            init_done.set_exception(EnvironmentInitError(reason))

    async def _initialise(self) -> grpc.aio.StreamStreamCall:
        trial = self.trial
        self._call = call = self._stub.RunTrial(metadata=(("trial-id", trial.id),))
        self.outbox = outbox = Outbox(f"{trial.id}/{self.name}", call.write, call.done_writing,
                                      on_failure=self._stream_lost)
        message = EnvInput(state=NORMAL)
        init = message.init_input
        init.name = self.name
        init.impl_name = trial.params.environment.implementation
        init.tick_id = trial.tick_id
        for actor in trial.actors:
            init.actors_in_trial.add(name=actor.name, actor_class=actor.actor_class)
        if trial.params.environment.HasField("config"):
            init.config.content = trial.params.environment.config.content
        outbox.send(message)
        await read_init_output(call.read, outbox, EnvInput, EnvironmentInitError,
                               _unexpected_before_init)
        return call

    def _sending(self) -> Outbox:
        """The stream's outbox, which exists from the start of initialisation on."""
        if self.outbox is None:
            raise RuntimeError(f"environment [{self.name}]: its stream is not open")
        return self.outbox

    async def _read_loop(self, read: Callable[[], Awaitable[Any]]) -> None:
        trial = self.trial
        while True:
            reply = await read()
            if reply is grpc.aio.EOF:
                return
            state = reply.state
            if state == NORMAL:
                self._received(reply)
            elif state == LAST:
                self.last_received = True
            elif state == LAST_ACK:
                self.last_ack.set()
            elif state == HEARTBEAT:
                self._sending().send(EnvInput(state=HEARTBEAT))
            elif state == END:
                log.warning("trial %s: environment sent END [%s]", trial.id, reply.details)
                return

    def _received(self, reply: environment_pb2.EnvRunTrialOutput) -> None:
        """A NORMAL message: observations, a reward, a message or details, into the trial."""
        trial = self.trial
        kind = reply.WhichOneof("data")
        if kind == "observation_set":
            trial.env_observed(reply.observation_set, self.last_received)
        elif kind == "reward":
            trial.reward_received(self.name, reply.reward)
        elif kind == "message":
            trial.message_received(self.name, reply.message)
        elif kind == "details":
            log.info("trial %s: environment details: %s", trial.id, reply.details)

    def _stream_lost(self, reason: str) -> None:
        # Before init_output, a failure is an init failure, which run() reports.
        if self.initialised and not self.ended and not self.last_ack.is_set():
            self.trial.environment_lost(f"Environment [{self.name}] stream failure [{reason}]")

    def dispatch_actions(self, message: environment_pb2.EnvRunTrialInput, last: bool) -> None:
        """Send an action set (built by the trial in ``message``), after LAST if final."""
        outbox = self._sending()
        if last:
            outbox.send(_LAST_MESSAGE)
            self.last_received = True
        outbox.send(message)

    def send_message(self, message: common_pb2.Message, tick_id: int) -> None:
        if self.outbox is None or self.ended:
            return
        self.outbox.send(addressed_message(EnvInput, message, tick_id, self.name))

    def end(self, details: str) -> None:
        """Queue END (with ``details`` if any) and the half-close."""
        if self.ended:
            return
        self.ended = True
        if self.outbox is None:
            return
        send_end(self.outbox, EnvInput, details)

    async def closed(self) -> None:
        if self.outbox is not None:
            await self.outbox.wait_closed(5.0)

    def cancel(self) -> None:
        if self._call is not None:
            self._call.cancel()
        if self.outbox is not None:
            self.outbox.cancel()
