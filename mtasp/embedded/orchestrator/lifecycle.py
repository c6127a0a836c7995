"""``TrialLifecycleSP``: what controllers call (start, terminate, inspect and watch trials)."""

from __future__ import annotations

import grpc
from cogment.api import common_pb2, orchestrator_pb2, orchestrator_pb2_grpc

from mtasp.embedded.orchestrator.server import Orchestrator, StartTrialError, status_reply, version_info


def metadata_values(context: grpc.aio.ServicerContext, key: str) -> list[str]:
    """The text values of metadata ``key`` (binary values exist only for ``-bin`` keys)."""
    return [value for name, value in (context.invocation_metadata() or ())
            if name == key and isinstance(value, str)]


class TrialLifecycleServicer(orchestrator_pb2_grpc.TrialLifecycleSPServicer):
    def __init__(self, orchestrator: Orchestrator) -> None:
        self._orchestrator = orchestrator

    async def StartTrial(self, request: orchestrator_pb2.TrialStartRequest,  # noqa: N802 (gRPC's name)
                         context: grpc.aio.ServicerContext) -> orchestrator_pb2.TrialStartReply:
        try:
            trial_id = await self._orchestrator.start_trial(request, request.user_id)
        except StartTrialError as error:
            await context.abort(grpc.StatusCode.UNKNOWN, f"TrialLifecycleSP/StartTrial failure: [{error}]")
        return orchestrator_pb2.TrialStartReply(trial_id=trial_id)

    async def TerminateTrial(self, request: orchestrator_pb2.TerminateTrialRequest,  # noqa: N802
                             context: grpc.aio.ServicerContext) -> orchestrator_pb2.TerminateTrialReply:
        trial_ids = metadata_values(context, "trial-id")
        if not trial_ids:
            await context.abort(grpc.StatusCode.UNKNOWN,
                                "TrialLifecycleSP/TerminateTrial failure: [No 'trial-id' key in metadata]")
        for trial_id in trial_ids:
            trial = self._orchestrator.trials.get(trial_id)
            if trial is None:
                continue
            if request.hard_termination:
                trial.terminate("Externally requested")
            else:
                trial.request_end()
        return orchestrator_pb2.TerminateTrialReply()

    async def GetTrialInfo(self, request: orchestrator_pb2.TrialInfoRequest,  # noqa: N802 (gRPC's name)
                           context: grpc.aio.ServicerContext) -> orchestrator_pb2.TrialInfoReply:
        trials = self._orchestrator.trials
        trial_ids = metadata_values(context, "trial-id")
        selected = [trials[i] for i in trial_ids if i in trials] if trial_ids else list(trials.values())
        reply = orchestrator_pb2.TrialInfoReply()
        for trial in selected:
            trial.fill_info(reply.trial.add(), request.get_latest_observation, request.get_actor_list)
        return reply

    async def WatchTrials(self, request: orchestrator_pb2.TrialListRequest,  # noqa: N802 (gRPC's name)
                          context: grpc.aio.ServicerContext) -> None:
        orchestrator = self._orchestrator
        watcher = orchestrator.watchers_add(request)
        try:
            while True:
                await context.write(await watcher.queue.get())
        finally:
            orchestrator.watchers.remove(watcher)

    async def Version(self, request: common_pb2.VersionRequest,  # noqa: N802 (gRPC's name)
                      context: grpc.aio.ServicerContext) -> common_pb2.VersionInfo:
        return version_info()

    async def Status(self, request: common_pb2.StatusRequest,  # noqa: N802
                     context: grpc.aio.ServicerContext) -> common_pb2.StatusReply:
        return status_reply(request)
