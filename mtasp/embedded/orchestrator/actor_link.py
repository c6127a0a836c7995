"""The orchestrator's end of one actor's stream: a service actor (we call it) or a client
actor (it calls us, see ``client_actors.py``). Both speak the same messages once connected."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING, Any

import grpc
from cogment.api import agent_pb2_grpc, common_pb2

from mtasp.embedded.orchestrator.routing import aggregate_value
from mtasp.embedded.orchestrator.streams import (
    END,
    HEARTBEAT,
    LAST,
    LAST_ACK,
    NORMAL,
    Outbox,
    addressed_message,
    read_init_output,
    rpc_reason,
    send_end,
)

if TYPE_CHECKING:
    from mtasp.embedded.orchestrator.trial import Trial

log = logging.getLogger("mtasp.orchestrator")

ActorInput = common_pb2.ActorRunTrialInput
_LAST_MESSAGE = ActorInput(state=LAST)


class ActorInitError(Exception):
    """The actor never answered its init data."""


def _unexpected_before_init(data: common_pb2.ActorRunTrialOutput) -> str:
    return f"Data [{data.WhichOneof('data')}] received before init data"


class ActorLink:
    """What the trial knows of one actor, and the sends it makes to it."""

    is_client = False

    def __init__(self, trial: Trial, index: int, params: common_pb2.ActorParams) -> None:
        self.trial = trial
        self.index = index
        self.params = params
        self.name = params.name
        self.actor_class = params.actor_class
        self.optional = params.optional
        self.default_action: bytes | None = (
            params.default_action.content if params.HasField("default_action") else None)
        self.outbox: Outbox | None = None
        self.initialised = False
        self.disengaged = False
        self.ended = False
        self.last_ack = asyncio.Event()
        self.init_done: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._rewards: dict[int, common_pb2.Reward] = {}  # tick -> sources waiting to go out

    # ---- sends ---------------------------------------------------------------------------
    def init_input(self) -> common_pb2.ActorRunTrialInput:
        message = ActorInput(state=NORMAL)
        init = message.init_input
        init.actor_name = self.name
        init.actor_class = self.actor_class
        init.impl_name = self.params.implementation
        init.env_name = self.trial.params.environment.name
        if self.params.HasField("config"):
            init.config.content = self.params.config.content
        return message

    def add_reward_source(self, source: common_pb2.RewardSource, tick_id: int) -> None:
        if self.disengaged:
            return
        reward = self._rewards.get(tick_id)
        if reward is None:
            reward = self._rewards[tick_id] = common_pb2.Reward(tick_id=tick_id, receiver_name=self.name)
        reward.sources.append(source)

    def dispatch_tick(self, observation: common_pb2.Observation, last: bool) -> None:
        """Send the pending rewards, then LAST if final, then the observation."""
        if self.disengaged or self.outbox is None:
            return
        send = self.outbox.send
        if self._rewards:
            rewards, self._rewards = self._rewards, {}
            for reward in rewards.values():
                reward.value = aggregate_value(reward.sources)
                send(ActorInput(state=NORMAL, reward=reward))
        if last:
            send(_LAST_MESSAGE)
        send(ActorInput(state=NORMAL, observation=observation))

    def send_message(self, message: common_pb2.Message, tick_id: int) -> None:
        if self.disengaged or self.outbox is None:
            return
        self.outbox.send(addressed_message(ActorInput, message, tick_id, self.name))

    def end(self, details: str) -> None:
        """Queue END (with ``details``) and the half-close; ``closed()`` waits for them."""
        if self.ended:
            return
        self.ended = True
        if self.outbox is None or self.outbox.broken:
            return
        send_end(self.outbox, ActorInput, details)

    async def closed(self) -> None:
        """Wait (boundedly) for END to be written, then release the stream."""
        if self.outbox is not None:
            await self.outbox.wait_closed(5.0)
        self._finished()

    def _finished(self) -> None:
        """Hook: the stream is over from the orchestrator's side."""

    def cancel(self) -> None:
        if self.outbox is not None:
            self.outbox.cancel()

    # ---- receives ------------------------------------------------------------------------
    def disengage(self, reason: str) -> None:
        if not self.disengaged:
            self.disengaged = True
            log.info("trial %s: actor [%s] disengaged: %s", self.trial.id, self.name, reason)
            self.trial.actor_disengaged(self)

    def handle(self, data: common_pb2.ActorRunTrialOutput) -> None:
        """Process one message read from the actor."""
        state = data.state
        if state == NORMAL:
            kind = data.WhichOneof("data")
            if kind == "action":
                self.trial.actor_acted(self, data.action)
            elif kind == "reward":
                self.trial.reward_received(self.name, data.reward)
            elif kind == "message":
                self.trial.message_received(self.name, data.message)
            elif kind == "init_output":
                raise ActorInitError("Repeated init data")
        elif state == LAST_ACK:
            self.last_ack.set()
        elif state == HEARTBEAT:
            if self.outbox is not None:  # it is: messages are read from the stream the outbox writes to
                self.outbox.send(ActorInput(state=HEARTBEAT))
        elif state == END:
            log.warning("trial %s: actor [%s] sent END [%s]", self.trial.id, self.name, data.details)

    async def read_loop(self, read: Callable[[], Awaitable[Any]]) -> str:
        """Read until the stream ends; return why it ended."""
        try:
            while not self.disengaged:
                data = await read()
                if data is grpc.aio.EOF:
                    return "end of stream"
                self.handle(data)
        except grpc.aio.AioRpcError as error:
            return rpc_reason(error)
        except ActorInitError as error:
            return str(error)
        return "disengaged"

    def stream_over(self, reason: str) -> None:
        """The actor's stream ended: it is gone for the rest of the trial."""
        if not self.ended:
            self.disengage(reason)
        self.last_ack.set()  # nothing more will come; don't wait for it at the end


class ServiceActorLink(ActorLink):
    """An actor served by an actor service: the orchestrator opens the stream."""

    def __init__(self, trial: Trial, index: int, params: common_pb2.ActorParams,
                 channel: grpc.aio.Channel) -> None:
        super().__init__(trial, index, params)
        self._stub = agent_pb2_grpc.ServiceActorSPStub(channel)
        self._call: grpc.aio.StreamStreamCall | None = None

    async def run(self) -> None:
        """Send the init data, wait for ``init_output``, then read until the stream ends."""
        self._call = call = self._stub.RunTrial(metadata=(("trial-id", self.trial.id),))
        self.outbox = Outbox(f"{self.trial.id}/{self.name}", call.write, call.done_writing,
                             on_failure=self.stream_over)
        self.outbox.send(self.init_input())
        try:
            await read_init_output(call.read, self.outbox, ActorInput, ActorInitError,
                                   _unexpected_before_init)
        except (grpc.aio.AioRpcError, ActorInitError) as error:
            reason = rpc_reason(error) if isinstance(error, grpc.aio.AioRpcError) else str(error)
            if not self.init_done.done():
                self.init_done.set_exception(ActorInitError(reason))
            self.stream_over(reason)
            return
        self.initialised = True
        if not self.init_done.done():
            self.init_done.set_result(None)
        self.stream_over(await self.read_loop(call.read))

    def cancel(self) -> None:
        super().cancel()
        if self._call is not None:
            self._call.cancel()


class ClientActorLink(ActorLink):
    """A ``cogment://client`` slot: the actor joins through ClientActorSP.RunTrial."""

    is_client = True

    def __init__(self, trial: Trial, index: int, params: common_pb2.ActorParams) -> None:
        super().__init__(trial, index, params)
        self.joined = False
        self.finished = asyncio.Event()  # set when the server handler may return

    async def serve(self, context: grpc.aio.ServicerContext) -> None:
        """Run the joined client's stream inside the ClientActorSP handler."""
        self.joined = True
        self.outbox = Outbox(f"{self.trial.id}/{self.name}", context.write,
                             on_failure=self.stream_over)
        self.outbox.send(self.init_input())
        self.initialised = True
        if not self.init_done.done():
            self.init_done.set_result(None)
        reader = asyncio.create_task(self.read_loop(context.read))
        finished = asyncio.create_task(self.finished.wait())
        try:
            await asyncio.wait((reader, finished), return_when=asyncio.FIRST_COMPLETED)
        finally:
            # A client that dies (kill -9) gets this handler cancelled by grpc.aio rather than
            # an EOF: it must be disengaged either way, or its trial waits on it until inactivity.
            if reader.done() or not finished.done():
                self.stream_over(_client_gone_reason(reader))
                self.outbox.cancel()
            # grpc.aio refuses a handler that returns with a read pending
            reader.cancel()
            finished.cancel()
            await asyncio.gather(reader, finished, return_exceptions=True)

    def stream_over(self, reason: str) -> None:
        super().stream_over(reason)
        if self.outbox is not None and self.outbox.broken:
            self.finished.set()

    def _finished(self) -> None:
        self.finished.set()

    def cancel(self) -> None:
        super().cancel()
        self.finished.set()


def _client_gone_reason(reader: asyncio.Task) -> str:
    """Why a client actor's stream is over, from its read loop if that finished."""
    if reader.done() and not reader.cancelled() and reader.exception() is None:
        return reader.result()
    return "the client actor's connection was lost"
