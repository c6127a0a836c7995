"""The gRPC face of the Directory: ``cogmentAPI.DirectorySP`` over a :class:`Database`."""

from __future__ import annotations

import asyncio
import logging
import random
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

import grpc
from cogment.api import common_pb2, directory_pb2, directory_pb2_grpc

from mtasp.embedded.directory import health
from mtasp.embedded.directory.database import Database, Record, RegistrationError
from mtasp.embedded.serving import (
    SERVER_OPTIONS,
    StopSignal,
    add_health,
    add_port,
    bind_host,
    serve_until_signal,
)

log = logging.getLogger("mtasp.directory")

TOKEN_METADATA = "authentication-token"
ACCEPTABLE_LOAD_RANGE = 10
COGMENT_VERSION = "2.22.0"  # the official release whose directory this one follows


@dataclass(frozen=True)
class DirectoryOptions:
    """What ``mtasp services directory`` runs with (the official flags)."""

    port: int = 9005
    grpc_reflection: bool = False
    persistence_file: str = ".cogment-directory-data"
    registration_lag: int = 0
    load_balancing: bool = False
    check_on_inquire: bool = False
    force_permanent: bool = False


def _token(context: grpc.aio.ServicerContext) -> str:
    return str(dict(context.invocation_metadata() or ()).get(TOKEN_METADATA, ""))


class DirectoryServicer(directory_pb2_grpc.DirectorySPServicer):
    def __init__(self, database: Database, options: DirectoryOptions) -> None:
        self.database = database
        self.options = options

    async def Register(self, request_iterator: AsyncIterator[directory_pb2.RegisterRequest],  # noqa: N802 (gRPC's name)
                       context: grpc.aio.ServicerContext) -> AsyncIterator[directory_pb2.RegisterReply]:
        token = _token(context)
        async for request in request_iterator:
            try:
                record, created = self.database.register(request, token)
            except RegistrationError as error:
                yield directory_pb2.RegisterReply(status=directory_pb2.RegisterReply.FAILED,
                                                  error_msg=str(error))
                continue
            if created and not record.permanent and not await health.check(record):
                log.debug("service %d failed its initial health check", record.service_id)
            yield directory_pb2.RegisterReply(status=directory_pb2.RegisterReply.OK,
                                              service_id=record.service_id, secret=record.secret)

    async def Deregister(self, request_iterator: AsyncIterator[directory_pb2.DeregisterRequest],  # noqa: N802 (gRPC's name)
                         context: grpc.aio.ServicerContext) -> AsyncIterator[directory_pb2.DeregisterReply]:
        token = _token(context)
        async for request in request_iterator:
            try:
                self.database.deregister(request.service_id, request.secret, token)
            except RegistrationError as error:
                yield directory_pb2.DeregisterReply(
                    status=directory_pb2.DeregisterReply.FAILED,
                    error_msg=f"Failed to deregister service ID [{request.service_id}]: [{error}]")
                continue
            yield directory_pb2.DeregisterReply(status=directory_pb2.DeregisterReply.OK)

    async def Inquire(self, request: directory_pb2.InquireRequest,  # noqa: N802 (gRPC's name)
                      context: grpc.aio.ServicerContext) -> AsyncIterator[directory_pb2.InquireReply]:
        token = _token(context)
        try:
            matches = await self._matches(request, token)
            for _ in range(self.options.registration_lag):
                if matches:
                    break
                await asyncio.sleep(1.0)  # the official lag: ask again each second
                matches = await self._matches(request, token)
        except RegistrationError as error:
            await context.abort(grpc.StatusCode.UNKNOWN, str(error))
        for record in self._order(matches):
            yield directory_pb2.InquireReply(data=record.data())

    async def _matches(self, request: directory_pb2.InquireRequest, token: str) -> list[Record]:
        matches = self.database.select(request, token)
        if self.options.check_on_inquire and matches:
            healthy = await asyncio.gather(*(health.check(record, rounds=1) for record in matches))
            matches = [record for record, ok in zip(matches, healthy, strict=True) if ok]
        return matches

    def _order(self, matches: list[Record]) -> list[Record]:
        if not self.options.load_balancing:
            return matches  # newest first
        usable = sorted((r for r in matches if r.load < health.UNSERVICEABLE_LOAD), key=lambda r: r.load)
        if not usable:
            return []
        lowest = usable[0].load
        chosen = [record for record in usable if record.load <= lowest + ACCEPTABLE_LOAD_RANGE]
        random.shuffle(chosen)
        return chosen

    async def Version(self, request: common_pb2.VersionRequest,  # noqa: N802 (gRPC's name)
                      context: grpc.aio.ServicerContext) -> common_pb2.VersionInfo:
        from mtasp import __version__

        info = common_pb2.VersionInfo()
        info.versions.add(name="cogment", version=COGMENT_VERSION)
        info.versions.add(name="mtasp-directory", version=__version__)
        return info

    async def Status(self, request: common_pb2.StatusRequest,  # noqa: N802 (gRPC's name)
                     context: grpc.aio.ServicerContext) -> common_pb2.StatusReply:
        reply = common_pb2.StatusReply()
        values = {"overall_load": "0", "nb_entries": str(len(self.database.records)),
                  "load_balancing": "enabled" if self.options.load_balancing else "disabled"}
        for name in request.names:
            if name == "*":
                reply.statuses.update(values)
                break
            if name in values:
                reply.statuses[name] = values[name]
        return reply


async def serve(options: DirectoryOptions, on_started: Callable[[], None] | None = None) -> None:
    """Serve until SIGINT/SIGTERM, checking the registrations' health meanwhile."""
    database = Database(options.persistence_file, options.force_permanent)
    stop = StopSignal()  # before add_port: see StopSignal
    server = grpc.aio.server(options=SERVER_OPTIONS)
    directory_pb2_grpc.add_DirectorySPServicer_to_server(DirectoryServicer(database, options), server)
    add_health(server, ("cogmentAPI.DirectorySP",))
    if options.grpc_reflection:
        from grpc_reflection.v1alpha import reflection

        name = directory_pb2.DESCRIPTOR.services_by_name["DirectorySP"].full_name
        reflection.enable_server_reflection([name, reflection.SERVICE_NAME], server)
    port = add_port(server, options.port)
    scanner = asyncio.get_running_loop().create_task(health.scan_forever(database))

    def started() -> None:
        log.info("directory listening on %s:%d (%d registrations, persistence file %s)", bind_host(), port,
                 len(database.records), options.persistence_file or "none")
        if on_started is not None:
            on_started()

    async def stopped() -> None:
        scanner.cancel()
        database.save()

    await serve_until_signal(server, stop, on_stop=stopped, on_started=started)
