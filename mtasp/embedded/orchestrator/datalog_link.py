"""Samples (one per tick) and the ``DatalogSP.RunTrialDatalog`` stream they go out on."""

from __future__ import annotations

import asyncio
import logging

import grpc
from cogment.api import common_pb2, datalog_pb2, datalog_pb2_grpc, environment_pb2

from mtasp.embedded.orchestrator.streams import Outbox

log = logging.getLogger("mtasp.orchestrator")

NO_DATA_TICK_ID = -2  # an actor's slot in a sample before (or without) its action
SAMPLE_FIELDS = ("info", "observations", "actions", "rewards", "messages",
                 "default_actors", "unavailable_actors")


class Sample:
    """What happened on one tick, kept as plain references until a datalog needs the proto."""

    __slots__ = ("actions", "default_actors", "messages", "observations", "out_of_sync", "rewards",
                 "special_events", "state", "tick_id", "timestamp", "unavailable_actors")

    def __init__(self, tick_id: int, timestamp: int, nb_actors: int, out_of_sync: bool = False) -> None:
        self.out_of_sync = out_of_sync
        self.tick_id = tick_id
        self.timestamp = timestamp
        self.state = common_pb2.UNKNOWN
        self.special_events: list[str] = []
        self.observations: environment_pb2.ObservationSet | None = None
        self.actions: list[common_pb2.Action | None] = [None] * nb_actors
        self.rewards: list[common_pb2.Reward] = []
        self.messages: list[common_pb2.Message] = []
        self.default_actors: list[int] = []
        self.unavailable_actors: list[int] = []

    def fill(self, sample: datalog_pb2.DatalogSample, excluded: frozenset[str]) -> None:
        """Write this sample into ``sample``, leaving the ``excluded`` fields empty."""
        if "info" not in excluded:
            info = sample.info
            info.tick_id = self.tick_id
            info.timestamp = self.timestamp
            info.state = self.state
            info.out_of_sync = self.out_of_sync
            info.special_events.extend(self.special_events)
        if "observations" not in excluded and self.observations is not None:
            sample.observations.CopyFrom(self.observations)
        if "actions" not in excluded:
            for action in self.actions:
                if action is None:
                    sample.actions.add(tick_id=NO_DATA_TICK_ID)
                else:
                    sample.actions.append(action)
        if "rewards" not in excluded:
            sample.rewards.extend(self.rewards)
        if "messages" not in excluded:
            sample.messages.extend(self.messages)
        if "default_actors" not in excluded:
            sample.default_actors.extend(self.default_actors)
        if "unavailable_actors" not in excluded:
            sample.unavailable_actors.extend(self.unavailable_actors)


def excluded_fields(params: common_pb2.TrialParams) -> frozenset[str]:
    """``datalog.exclude_fields``, lower-cased; unknown names are logged and ignored."""
    fields = set()
    for field in params.datalog.exclude_fields:
        name = field.lower()
        if name in SAMPLE_FIELDS:
            fields.add(name)
        else:
            log.warning("datalog excluded field [%s] is not a sample log field", field)
    return frozenset(fields)


class DatalogLink:
    """Writes the trial params, then samples; drains and ignores the replies."""

    def __init__(self, trial_id: str, user_id: str, params: common_pb2.TrialParams,
                 channel: grpc.aio.Channel) -> None:
        self._excluded = excluded_fields(params)
        stub = datalog_pb2_grpc.DatalogSPStub(channel)
        self._call = stub.RunTrialDatalog(metadata=(("trial-id", trial_id), ("user-id", user_id)))
        self._outbox = Outbox(f"{trial_id}/datalog", self._call.write, self._call.done_writing,
                              on_failure=lambda reason: log.error(
                                  "trial %s: datalog failure [%s]", trial_id, reason))
        self._outbox.send(datalog_pb2.RunTrialDatalogInput(trial_params=params))
        self._drain_task = asyncio.get_running_loop().create_task(self._drain())

    async def _drain(self) -> None:
        try:
            while await self._call.read() is not grpc.aio.EOF:
                pass
        except grpc.aio.AioRpcError as error:
            if error.code() != grpc.StatusCode.CANCELLED:
                log.debug("datalog stream ended: %s", error.code().name)

    def add(self, sample: Sample) -> None:
        message = datalog_pb2.RunTrialDatalogInput()
        message.sample.SetInParent()  # the oneof stays "sample" even with every field excluded
        sample.fill(message.sample, self._excluded)
        self._outbox.send(message)

    async def close(self, timeout: float = 10.0) -> None:
        """Half-close after the queued samples, then wait for the datalog to finish its side.

        Cancelling earlier would make gRPC drop the samples the datalog has not read yet.
        """
        self._outbox.close()
        await self._outbox.wait_closed(timeout)
        await asyncio.wait((self._drain_task,), timeout=timeout)

    def cancel(self) -> None:
        self._outbox.cancel()
        self._call.cancel()
