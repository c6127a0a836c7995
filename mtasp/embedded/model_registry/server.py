"""The gRPC face of the model registry: ``cogmentAPI.ModelRegistrySP`` over a :class:`ModelRegistry`.

The servicer only translates: protobuf messages to and from the registry's dataclasses, and
the registry's errors to status codes (:data:`STATUS_CODES`). :func:`serve` wires archive,
registry and gRPC server together and runs them until SIGINT/SIGTERM.
"""

from __future__ import annotations

import base64
import contextlib
import errno
import hashlib
import logging
from collections.abc import AsyncIterator, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import cogment.api.common_pb2 as common_api
import cogment.api.model_registry_pb2 as registry_api
import cogment.api.model_registry_pb2_grpc as registry_grpc
import grpc
from cogment.api import directory_pb2

import mtasp
from mtasp.embedded.directory.client import DirectoryError, Registration, RegistrationOptions
from mtasp.embedded.model_registry.registry import (
    DamagedArchiveError,
    InvalidRequestError,
    ModelRegistry,
    RegistryClosedError,
    RegistryError,
    Retention,
    UnknownModelError,
    UnknownVersionError,
)
from mtasp.embedded.model_registry.storage import Archive, ModelInfo, VersionInfo
from mtasp.embedded.serving import StopSignal, add_health, add_port, bind_host

log = logging.getLogger(__name__)
T = TypeVar("T")

MIB = 1024 * 1024
DEFAULT_SENT_VERSION_CHUNK_SIZE = 2 * MIB  # what the official registry and the SDK send
# The SDK's channels receive messages of at most 4 MiB; a chunk also carries a few bytes of framing.
MAX_SENT_VERSION_CHUNK_SIZE = 4 * MIB - 1024
# Accept chunks larger than the SDK's 2 MiB from other clients; the data itself has no limit.
MAX_RECEIVED_MESSAGE_SIZE = 64 * MIB

STATUS_CODES: dict[type[RegistryError], grpc.StatusCode] = {
    UnknownModelError: grpc.StatusCode.NOT_FOUND,
    UnknownVersionError: grpc.StatusCode.NOT_FOUND,
    InvalidRequestError: grpc.StatusCode.INVALID_ARGUMENT,
    DamagedArchiveError: grpc.StatusCode.DATA_LOSS,
    RegistryClosedError: grpc.StatusCode.UNAVAILABLE,
}


@contextlib.asynccontextmanager
async def _status_on_error(context: grpc.aio.ServicerContext) -> AsyncIterator[None]:
    try:
        yield
    except RegistryError as error:
        if isinstance(error, DamagedArchiveError):  # the client may only see "no such version"
            log.error("%s", error)
        await context.abort(STATUS_CODES[type(error)], str(error))
    except OSError as error:  # the archive's disk is full, or its folder gone: say so, naming the file
        log.error("archive failed: %s", error)
        code = grpc.StatusCode.RESOURCE_EXHAUSTED if error.errno == errno.ENOSPC else grpc.StatusCode.INTERNAL
        await context.abort(code, f"the model registry's archive failed: {error}")


def _parse_handle(handle: str, name: str) -> int:
    """A paging handle: empty for the first page, else the decimal string a reply gave."""
    if handle == "":
        return 0
    if not handle.isdigit():
        raise InvalidRequestError(f"invalid {name} {handle!r}: leave it empty or pass back the one"
                                  " a reply gave")
    return int(handle)


def _requested_page(requested: Iterable[T], start: int, count: int) -> list[T]:
    """The requested items from ``start`` on: at most ``count`` of them, or all if ``count <= 0``."""
    wanted = list(requested)[start:]
    return wanted[:count] if count > 0 else wanted


def _version_info_pb(info: VersionInfo) -> registry_api.ModelVersionInfo:
    return registry_api.ModelVersionInfo(
        model_id=info.model_id,
        version_number=info.version_number,
        creation_timestamp=info.creation_timestamp,
        archived=info.archived,
        data_hash=info.data_hash,
        data_size=info.data_size,
        user_data=info.user_data,
    )


def _model_info_pb(info: ModelInfo) -> registry_api.ModelInfo:
    return registry_api.ModelInfo(model_id=info.model_id, user_data=info.user_data)


@dataclass
class _ReceivedVersion:
    header: registry_api.ModelVersionInfo
    data: bytes
    data_hash: str


class ModelRegistryServicer(registry_grpc.ModelRegistrySPServicer):
    """Serves a :class:`ModelRegistry` with the semantics of the official Go registry."""

    def __init__(self, registry: ModelRegistry,
                 sent_version_chunk_size: int = DEFAULT_SENT_VERSION_CHUNK_SIZE) -> None:
        if not 1 <= sent_version_chunk_size <= MAX_SENT_VERSION_CHUNK_SIZE:
            raise ValueError(f"the sent version chunk size must be between 1 and"
                             f" {MAX_SENT_VERSION_CHUNK_SIZE} bytes, not {sent_version_chunk_size}")
        self._registry = registry
        self._chunk_size = sent_version_chunk_size

    async def CreateOrUpdateModel(self, request: registry_api.CreateOrUpdateModelRequest,  # noqa: N802
                                  context: grpc.aio.ServicerContext) -> registry_api.CreateOrUpdateModelReply:
        async with _status_on_error(context):
            info = ModelInfo(request.model_info.model_id, dict(request.model_info.user_data))
            await self._registry.create_or_update_model(info)
        return registry_api.CreateOrUpdateModelReply()

    async def DeleteModel(self, request: registry_api.DeleteModelRequest,  # noqa: N802 (gRPC's name)
                          context: grpc.aio.ServicerContext) -> registry_api.DeleteModelReply:
        async with _status_on_error(context):
            await self._registry.delete_model(request.model_id)
        return registry_api.DeleteModelReply()

    async def RetrieveModels(self, request: registry_api.RetrieveModelsRequest,  # noqa: N802 (gRPC's name)
                             context: grpc.aio.ServicerContext) -> registry_api.RetrieveModelsReply:
        async with _status_on_error(context):
            offset = _parse_handle(request.model_handle, "model_handle")
            if request.model_ids:
                wanted = _requested_page(request.model_ids, offset, request.models_count)
                infos = [self._registry.get_model(model_id) for model_id in wanted]
            else:
                infos = self._registry.list_models(offset, request.models_count)
        return registry_api.RetrieveModelsReply(
            model_infos=[_model_info_pb(info) for info in infos],
            next_model_handle=str(offset + len(infos)),
        )

    async def CreateVersion(self, request_iterator: AsyncIterator[registry_api.CreateVersionRequestChunk],  # noqa: N802
                            context: grpc.aio.ServicerContext) -> registry_api.CreateVersionReply:
        async with _status_on_error(context):
            received = await self._receive_version(request_iterator)
            header = received.header
            info = await self._registry.create_version(
                header.model_id,
                received.data,
                received.data_hash,
                archived=header.archived,
                user_data=dict(header.user_data),
                creation_timestamp=header.creation_timestamp,
            )
        log.debug("created version %d of model %r (%d bytes, archived=%s)",
                  info.version_number, info.model_id, info.data_size, info.archived)
        return registry_api.CreateVersionReply(version_info=_version_info_pb(info))

    async def _receive_version(self, request_iterator: AsyncIterator[Any]) -> _ReceivedVersion:
        """Read a header then body chunks, checking them against the announced size and hash."""
        header = None
        chunks: list[bytes] = []
        received = 0
        digest = hashlib.sha256()
        async for message in request_iterator:
            kind = message.WhichOneof("msg")
            if header is None:
                if kind != "header":
                    raise InvalidRequestError("the first message of a CreateVersion stream must be a header")
                header = message.header.version_info
                self._registry.get_model(header.model_id)  # fail before receiving the data
                continue
            if kind != "body":
                raise InvalidRequestError("a CreateVersion stream has one header, then only body chunks")
            chunk = message.body.data_chunk
            received += len(chunk)
            if received > header.data_size:
                raise InvalidRequestError(f"received more data than the announced data_size of"
                                          f" {header.data_size} bytes")
            digest.update(chunk)
            chunks.append(chunk)
        if header is None:
            raise InvalidRequestError("empty CreateVersion stream: no header")
        if received != header.data_size:
            raise InvalidRequestError(f"the stream ended after {received} bytes of data, but data_size"
                                      f" announced {header.data_size}")
        data_hash = base64.b64encode(digest.digest()).decode("ascii")
        if header.data_hash and header.data_hash != data_hash:
            raise InvalidRequestError(f"the data's SHA-256 (base64) is {data_hash!r}, but the header"
                                      f" announced {header.data_hash!r}")
        return _ReceivedVersion(header, b"".join(chunks), data_hash)

    async def RetrieveVersionInfos(  # noqa: N802 (gRPC's name)
            self, request: registry_api.RetrieveVersionInfosRequest, context: grpc.aio.ServicerContext,
    ) -> registry_api.RetrieveVersionInfosReply:
        async with _status_on_error(context):
            start = _parse_handle(request.version_handle, "version_handle")
            if request.version_numbers:
                # The handle is an offset into the requested numbers.
                wanted = _requested_page(request.version_numbers, start, request.versions_count)
                infos = [self._registry.version_info(request.model_id, number) for number in wanted]
                next_handle = start + len(infos)
            else:
                # The handle is the first version number wanted.
                infos = self._registry.list_versions(request.model_id, max(start, 1), request.versions_count)
                next_handle = infos[-1].version_number + 1 if infos else start
        return registry_api.RetrieveVersionInfosReply(
            version_infos=[_version_info_pb(info) for info in infos],
            next_version_handle=str(next_handle),
        )

    async def RetrieveVersionData(  # noqa: N802 (gRPC's name)
            self, request: registry_api.RetrieveVersionDataRequest, context: grpc.aio.ServicerContext,
    ) -> AsyncIterator[registry_api.RetrieveVersionDataReplyChunk]:
        async with _status_on_error(context):
            data = await self._registry.version_data(request.model_id, request.version_number)
        for chunk in _chunks(data, self._chunk_size):
            yield registry_api.RetrieveVersionDataReplyChunk(data_chunk=chunk)

    async def VersionUpdate(  # noqa: N802 (gRPC's name)
            self, request: registry_api.VersionUpdateRequest, context: grpc.aio.ServicerContext,
    ) -> AsyncIterator[registry_api.VersionUpdateReply]:
        try:
            # The official registry answers INVALID_ARGUMENT, not NOT_FOUND, for an unknown model.
            self._registry.get_model(request.model_id)
        except (UnknownModelError, InvalidRequestError) as error:
            await context.abort(grpc.StatusCode.INVALID_ARGUMENT, str(error))
        async with _status_on_error(context):
            async for info in self._registry.watch_latest(request.model_id):
                yield registry_api.VersionUpdateReply(version_info=_version_info_pb(info))

    async def Version(self, request: common_api.VersionRequest,  # noqa: N802 (gRPC's name)
                      context: grpc.aio.ServicerContext) -> common_api.VersionInfo:
        return common_api.VersionInfo(versions=[
            common_api.VersionInfo.Version(name="mtasp-model-registry", version=mtasp.__version__),
        ])

    async def Status(self, request: common_api.StatusRequest,  # noqa: N802 (gRPC's name)
                     context: grpc.aio.ServicerContext) -> common_api.StatusReply:
        reply = common_api.StatusReply()
        for name in request.names:
            if name in ("overall_load", "*"):
                reply.statuses["overall_load"] = "0"
        return reply


def _chunks(data: bytes, size: int) -> Iterator[bytes]:
    """``data`` in slices of ``size`` bytes; empty data is one empty chunk, as the official one sends."""
    if not data:
        yield b""
        return
    view = memoryview(data)
    for offset in range(0, len(data), size):
        yield bytes(view[offset: offset + size])


@dataclass(frozen=True)
class RegistryOptions:
    """What ``mtasp services model_registry`` runs with (see its ``--help``)."""

    port: int = 9002
    archive_dir: Path = Path(".cogment/model_registry")
    cache_max_items: int = 100
    cache_max_bytes: int = 1 << 30
    archive_keep_last: int = 0
    archive_keep_every: int = 0
    sent_version_chunk_size: int = DEFAULT_SENT_VERSION_CHUNK_SIZE
    grpc_reflection: bool = False
    extensions: frozenset[str] = frozenset()  # registry.EXTENSIONS on; none: the official rules


def build_server(registry: ModelRegistry, options: RegistryOptions) -> grpc.aio.Server:
    """A gRPC server (not yet bound nor started) serving ``registry``."""
    server = grpc.aio.server(options=[
        ("grpc.max_receive_message_length", MAX_RECEIVED_MESSAGE_SIZE),
        ("grpc.so_reuseport", 0),  # a second registry on a taken port must fail, not share it
    ])
    registry_grpc.add_ModelRegistrySPServicer_to_server(
        ModelRegistryServicer(registry, options.sent_version_chunk_size), server)
    add_health(server, ("cogmentAPI.ModelRegistrySP",))
    if options.grpc_reflection:
        from grpc_reflection.v1alpha import reflection

        service_name = registry_api.DESCRIPTOR.services_by_name["ModelRegistrySP"].full_name
        reflection.enable_server_reflection([service_name, reflection.SERVICE_NAME], server)
    return server


async def serve(options: RegistryOptions, directory: RegistrationOptions | None = None) -> None:
    """Load the archive, serve until SIGINT/SIGTERM, then end the watchers and stop.

    With ``directory.endpoint`` set, the registry registers itself there once serving and
    deregisters when it stops (a registration failure is logged; the registry still serves).

    Raises :class:`~mtasp.embedded.model_registry.storage.ArchiveError` for an unusable
    archive folder and :class:`OSError` for a port that cannot be bound.
    """
    retention = Retention(options.archive_keep_last, options.archive_keep_every)
    registry = ModelRegistry(Archive(options.archive_dir), options.cache_max_items, options.cache_max_bytes,
                             retention, options.extensions)
    await registry.open()
    server = build_server(registry, options)
    stop = StopSignal()  # before add_port: see StopSignal
    port = add_port(server, options.port, option="--port")
    try:
        await server.start()
        log.info("model registry listening on %s:%d (archive %s, %s; cache of %d versions, %d bytes)",
                 bind_host(), port, options.archive_dir, retention, options.cache_max_items,
                 options.cache_max_bytes)
        registration = Registration(directory or RegistrationOptions(), directory_pb2.MODEL_REGISTRY_SERVICE,
                                    port, mtasp.__version__)
        try:
            await registration.open()
        except DirectoryError as error:
            log.error("directory registration failed: %s", error)
        await stop.wait()
        await registration.close()
        log.info("stopping the model registry")
        registry.close()
        await server.stop(grace=2.0)
    finally:
        stop.remove()
