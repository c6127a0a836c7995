"""The gRPC face of the trial datastore: ``TrialDatastoreSP`` and ``DatalogSP`` over a :class:`TrialStore`.

Replies and error texts follow the official servers (``grpcservers/trialDatastoreServer.go``,
``grpcservers/datalogServer.go``).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import grpc
from cogment.api import (
    common_pb2,
    datalog_pb2,
    datalog_pb2_grpc,
    directory_pb2,
    trial_datastore_pb2,
    trial_datastore_pb2_grpc,
)

from mtasp.embedded.directory.client import DirectoryError, Registration, RegistrationOptions
from mtasp.embedded.serving import (
    SERVER_OPTIONS,
    StopSignal,
    add_health,
    add_port,
    bind_host,
    refuse_stream,
    serve_until_signal,
)
from mtasp.embedded.trial_datastore.samples import filter_sample, stored_sample
from mtasp.embedded.trial_datastore.store import (
    DEFAULT_MAX_SAMPLES_SIZE,
    RecordFile,
    StoredTrial,
    TrialStore,
    UnknownTrialError,
)

log = logging.getLogger("mtasp.trial_datastore")

DATALOG_USER_ID = "log exporter server"  # what the official datalog server records as the user
ADD_SAMPLE_CHUNK = 100
FOLLOW_QUEUE = 64  # samples read ahead per RetrieveSamples call
COGMENT_VERSION = "2.22.0"
_DONE = None


@dataclass(frozen=True)
class DatastoreOptions:
    port: int = 9003
    grpc_reflection: bool = False
    memory_storage_max_samples_size: int = DEFAULT_MAX_SAMPLES_SIZE
    file_storage: str = ""  # empty: the memory store


NO_TRIAL_ID_TO_ADD = "Missing expected 'trial-id' header metadata defining the id of the trial to add"


def _trial_id(context: grpc.aio.ServicerContext) -> str | None:
    values = [str(value) for key, value in context.invocation_metadata() or () if key == "trial-id"]
    return values[0] if len(values) == 1 else None


def status_reply(request: common_pb2.StatusRequest) -> common_pb2.StatusReply:
    reply = common_pb2.StatusReply()
    if any(name in ("*", "overall_load") for name in request.names):
        reply.statuses["overall_load"] = "0"
    return reply


def version_info(name: str) -> common_pb2.VersionInfo:
    from mtasp import __version__

    info = common_pb2.VersionInfo()
    info.versions.add(name="cogment", version=COGMENT_VERSION)
    info.versions.add(name=name, version=__version__)
    return info


class TrialDatastoreServicer(trial_datastore_pb2_grpc.TrialDatastoreSPServicer):
    def __init__(self, store: TrialStore) -> None:
        self.store = store

    async def RetrieveTrials(self, request: trial_datastore_pb2.RetrieveTrialsRequest,  # noqa: N802 (gRPC's name)
                             context: grpc.aio.ServicerContext) -> trial_datastore_pb2.RetrieveTrialsReply:
        try:
            start = int(request.trial_handle) if request.trial_handle else 0
        except ValueError:
            await context.abort(
                grpc.StatusCode.INVALID_ARGUMENT,
                f"Invalid value for `page_handle` ({request.trial_handle!r}) only empty or values"
                " provided by a previous call should be used",
            )
        count = request.trials_count
        if request.trial_ids and len(request.trial_ids) < count:
            count = len(request.trial_ids)
        ids, properties = list(request.trial_ids), dict(request.properties)
        if request.timeout > 0:
            trials, next_position = await self._observe(ids, properties, start, count, request.timeout / 1000)
        else:
            trials, next_position = self.store.select(ids, properties, start, request.trials_count)
        return trial_datastore_pb2.RetrieveTrialsReply(
            trial_infos=[trial.info() for trial in trials], next_trial_handle=str(next_position)
        )

    async def _observe(self, ids: list[str], properties: dict[str, str], start: int, count: int,
                       timeout_s: float) -> tuple[list[StoredTrial], int]:
        """Matching trials as they are listed, until ``count`` of them (0: any number) or the timeout."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        found: list[StoredTrial] = []
        next_position, position = 0, max(start, 0)
        while True:
            changed = self.store.changed
            batch, _ = self.store.select(ids, properties, position, 0)
            for trial in batch:
                found.append(trial)
                next_position = self.store.order.index(trial.trial_id) + 1
                if count and len(found) >= count:
                    return found, next_position
            position = len(self.store.order)  # the next pass looks only at trials added meanwhile
            try:
                await asyncio.wait_for(changed.wait(), deadline - loop.time())
            except TimeoutError:
                return found, next_position

    async def RetrieveSamples(  # noqa: N802 (gRPC's name)
            self, request: trial_datastore_pb2.RetrieveSamplesRequest, context: grpc.aio.ServicerContext,
    ) -> AsyncIterator[trial_datastore_pb2.RetrieveSampleReply]:
        try:
            trials = [self.store.get(trial_id) for trial_id in request.trial_ids]
        except UnknownTrialError as error:
            await context.abort(grpc.StatusCode.UNKNOWN, str(error))
        queue: asyncio.Queue = asyncio.Queue(FOLLOW_QUEUE)
        followers = [asyncio.create_task(self._follow(trial, request, queue)) for trial in trials]
        try:
            remaining = len(followers)
            while remaining:
                sample = await queue.get()
                if sample is _DONE:
                    remaining -= 1
                else:
                    yield trial_datastore_pb2.RetrieveSampleReply(trial_sample=sample)
        finally:
            for follower in followers:
                follower.cancel()

    async def _follow(self, trial: StoredTrial, request: trial_datastore_pb2.RetrieveSamplesRequest,
                      queue: asyncio.Queue[Any]) -> None:
        """Every sample of ``trial``, waiting for the next until its ENDED one (or its deletion)."""
        index = 0
        while True:
            changed = self.store.changed
            while index < len(trial.samples):
                raw = trial_datastore_pb2.StoredTrialSample.FromString(self.store.sample(trial, index))
                await queue.put(filter_sample(raw, trial.params, request))
                index += 1
            if trial.ended or trial.evicted or self.store.trials.get(trial.trial_id) is not trial:
                break
            await changed.wait()
        await queue.put(_DONE)

    async def AddTrial(self, request: trial_datastore_pb2.AddTrialRequest,  # noqa: N802 (gRPC's name)
                       context: grpc.aio.ServicerContext) -> trial_datastore_pb2.AddTrialReply:
        trial_id = _trial_id(context)
        if trial_id is None:
            await context.abort(grpc.StatusCode.INVALID_ARGUMENT, NO_TRIAL_ID_TO_ADD)
        self.store.add_trial(trial_id, request.user_id, request.trial_params)
        return trial_datastore_pb2.AddTrialReply()

    async def AddSample(self, request_iterator: AsyncIterator[trial_datastore_pb2.AddSampleRequest],  # noqa: N802 (gRPC's name)
                        context: grpc.aio.ServicerContext) -> trial_datastore_pb2.AddSamplesReply:
        trial_id = _trial_id(context)
        if trial_id is None:
            await refuse_stream(context, request_iterator.__anext__, grpc.StatusCode.INVALID_ARGUMENT,
                                NO_TRIAL_ID_TO_ADD)
        chunk: list[trial_datastore_pb2.StoredTrialSample] = []
        async for request in request_iterator:
            if request.trial_sample.trial_id not in ("", trial_id):
                await context.abort(
                    grpc.StatusCode.INVALID_ARGUMENT,
                    "'AddSampleRequest.TrialSample.trial_id' should be left undefined or should"
                    " match the header metadata 'trial-id'",
                )
            request.trial_sample.trial_id = trial_id
            chunk.append(request.trial_sample)
            if len(chunk) == ADD_SAMPLE_CHUNK:
                await self._add(chunk, context)
                chunk = []
        if chunk:
            await self._add(chunk, context)
        return trial_datastore_pb2.AddSamplesReply()

    async def _add(self, chunk: list[trial_datastore_pb2.StoredTrialSample],
                   context: grpc.aio.ServicerContext) -> None:
        try:
            self.store.add_samples(chunk)
        except UnknownTrialError as error:
            await context.abort(
                grpc.StatusCode.INTERNAL, f"Internal error while adding a chunk of samples {str(error)!r}"
            )

    async def DeleteTrials(self, request: trial_datastore_pb2.DeleteTrialsRequest,  # noqa: N802 (gRPC's name)
                           context: grpc.aio.ServicerContext) -> trial_datastore_pb2.DeleteTrialsReply:
        self.store.delete(list(request.trial_ids))
        return trial_datastore_pb2.DeleteTrialsReply()

    async def Version(self, request: common_pb2.VersionRequest,  # noqa: N802 (gRPC's name)
                      context: grpc.aio.ServicerContext) -> common_pb2.VersionInfo:
        return version_info("mtasp-trial-datastore")

    async def Status(self, request: common_pb2.StatusRequest,  # noqa: N802 (gRPC's name)
                     context: grpc.aio.ServicerContext) -> common_pb2.StatusReply:
        return status_reply(request)


class DatalogServicer(datalog_pb2_grpc.DatalogSPServicer):
    """The trials' datalog endpoint: each trial's samples go into the store as they come."""

    def __init__(self, store: TrialStore) -> None:
        self.store = store

    async def RunTrialDatalog(  # noqa: N802 (gRPC's name)
            self, request_iterator: AsyncIterator[datalog_pb2.RunTrialDatalogInput],
            context: grpc.aio.ServicerContext,
    ) -> AsyncIterator[datalog_pb2.RunTrialDatalogOutput]:
        trial_id = _trial_id(context)
        if trial_id is None:
            await refuse_stream(context, request_iterator.__anext__, grpc.StatusCode.INVALID_ARGUMENT,
                                'DatalogServer.RunTrialDatalog: missing required header "trial-id"')
        params = None
        async for request in request_iterator:
            if params is None:
                if not request.HasField("trial_params"):
                    await context.abort(
                        grpc.StatusCode.INVALID_ARGUMENT,
                        'DatalogServer.RunTrialDatalog: initial message is not of type "cogment.TrialParams"',
                    )
                params = request.trial_params
                self.store.add_trial(trial_id, DATALOG_USER_ID, params)
            elif request.HasField("sample"):
                self.store.add_samples([stored_sample(trial_id, request.sample, params)])
            else:
                await context.abort(
                    grpc.StatusCode.INVALID_ARGUMENT,
                    'DatalogServer.RunTrialDatalog: body message is not of type "cogment.DatalogSample"',
                )
            yield datalog_pb2.RunTrialDatalogOutput()  # the official server acknowledges each message

    async def Version(self, request: common_pb2.VersionRequest,  # noqa: N802 (gRPC's name)
                      context: grpc.aio.ServicerContext) -> common_pb2.VersionInfo:
        return version_info("mtasp-datalog")

    async def Status(self, request: common_pb2.StatusRequest,  # noqa: N802 (gRPC's name)
                     context: grpc.aio.ServicerContext) -> common_pb2.StatusReply:
        return status_reply(request)


def open_store(options: DatastoreOptions) -> TrialStore:
    """The file store at ``options.file_storage``, else the memory store."""
    if options.file_storage:
        return TrialStore(file=RecordFile(Path(options.file_storage)))
    return TrialStore(options.memory_storage_max_samples_size)


async def serve(options: DatastoreOptions, directory: RegistrationOptions | None = None) -> None:
    """Serve until SIGINT/SIGTERM; registered (datastore and datalog) in ``directory`` if given."""
    store = open_store(options)
    stop = StopSignal()  # before add_port: see StopSignal
    server = grpc.aio.server(options=SERVER_OPTIONS)
    trial_datastore_pb2_grpc.add_TrialDatastoreSPServicer_to_server(TrialDatastoreServicer(store), server)
    datalog_pb2_grpc.add_DatalogSPServicer_to_server(DatalogServicer(store), server)
    add_health(server, ("cogmentAPI.TrialDatastoreSP", "cogmentAPI.DatalogSP"))
    if options.grpc_reflection:
        from grpc_reflection.v1alpha import reflection

        names = [
            trial_datastore_pb2.DESCRIPTOR.services_by_name["TrialDatastoreSP"].full_name,
            datalog_pb2.DESCRIPTOR.services_by_name["DatalogSP"].full_name,
            reflection.SERVICE_NAME,
        ]
        reflection.enable_server_reflection(names, server)
    port = add_port(server, options.port)
    registrations = [
        Registration(directory or RegistrationOptions(), kind, port, COGMENT_VERSION)
        for kind in (directory_pb2.DATASTORE_SERVICE, directory_pb2.DATALOG_SERVICE)
    ]

    def started() -> None:
        log.info(
            "trial datastore listening on %s:%d (%s)",
            bind_host(),
            port,
            f"file store {options.file_storage}"
            if options.file_storage
            else f"memory store of at most {options.memory_storage_max_samples_size} bytes of samples",
        )
        asyncio.get_running_loop().create_task(_register(registrations))

    async def stopped() -> None:
        await asyncio.gather(*(registration.close() for registration in registrations))
        store.close()

    await serve_until_signal(server, stop, on_stop=stopped, on_started=started)


async def _register(registrations: list[Registration]) -> None:
    for registration in registrations:
        try:
            await registration.open()
        except DirectoryError as error:
            log.error("directory registration failed: %s", error)
