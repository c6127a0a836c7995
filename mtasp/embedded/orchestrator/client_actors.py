"""``ClientActorSP``: actors that connect to the orchestrator to take a ``cogment://client`` slot."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

import grpc
from cogment.api import common_pb2, orchestrator_pb2_grpc

from mtasp.embedded.orchestrator.lifecycle import metadata_values
from mtasp.embedded.orchestrator.server import Orchestrator, status_reply, version_info
from mtasp.embedded.orchestrator.trial import Trial
from mtasp.embedded.serving import refuse_stream

JOIN_TIMEOUT_S = 30.0  # the SDK gives up on its own join after 30 s too


def _failure(error: Exception) -> str:
    return f"ClientActorSP::RunTrial failure: [{error}]"


async def _refuse(context: grpc.aio.ServicerContext, error: Exception) -> None:
    await context.abort(grpc.StatusCode.UNKNOWN, _failure(error))


class ClientActorServicer(orchestrator_pb2_grpc.ClientActorSPServicer):
    def __init__(self, orchestrator: Orchestrator) -> None:
        self._orchestrator = orchestrator

    async def RunTrial(self, request_iterator: AsyncIterator[common_pb2.ActorRunTrialOutput],  # noqa: N802
                       context: grpc.aio.ServicerContext) -> None:
        try:
            trial = self._trial_to_join(context)
        except ValueError as error:
            await refuse_stream(context, context.read, grpc.StatusCode.UNKNOWN, _failure(error))
        try:
            init = await asyncio.wait_for(self._read_init(context), JOIN_TIMEOUT_S)
            if init is None:
                return
            slot = trial.client_slot(init.actor_name, init.actor_class)
        except (ValueError, TimeoutError) as error:
            await _refuse(context, error)
        await slot.serve(context)

    def _trial_to_join(self, context: grpc.aio.ServicerContext) -> Trial:
        trial_ids = metadata_values(context, "trial-id")
        if len(trial_ids) != 1:
            raise ValueError("Exactly one 'trial-id' key expected in metadata")
        trial = self._orchestrator.trials.get(trial_ids[0])
        if trial is None:
            raise ValueError("Unknown trial for actor to join")
        return trial

    @staticmethod
    async def _read_init(context: grpc.aio.ServicerContext) -> common_pb2.ActorInitialOutput | None:
        while True:
            data = await context.read()
            if data is grpc.aio.EOF or data.state == common_pb2.END:
                return None
            if data.state == common_pb2.HEARTBEAT:
                await context.write(common_pb2.ActorRunTrialInput(state=common_pb2.HEARTBEAT))
            elif data.state == common_pb2.NORMAL and data.HasField("init_output"):
                return data.init_output
            else:
                raise ValueError(f"Init data failure [Data [{data.WhichOneof('data')}] received "
                                 f"before init data]")

    async def Version(self, request: common_pb2.VersionRequest,  # noqa: N802 (gRPC's name)
                      context: grpc.aio.ServicerContext) -> common_pb2.VersionInfo:
        return version_info()

    async def Status(self, request: common_pb2.StatusRequest,  # noqa: N802 (gRPC's name)
                     context: grpc.aio.ServicerContext) -> common_pb2.StatusReply:
        return status_reply(request)
