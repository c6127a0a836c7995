"""A Directory client: register, deregister, inquire, and resolve ``cogment://discover`` queries.

Used by the embedded orchestrator (trial endpoints), by our services to register themselves
(:class:`Registration`, as the official services do with ``--directory_endpoint``), and by
``mtasp client directory``.
"""

from __future__ import annotations

import logging
import socket
from dataclasses import dataclass, field
from typing import Any

import grpc
from cogment.api import directory_pb2, directory_pb2_grpc

from mtasp.embedded.directory.endpoints import TYPE_NAMES, DiscoveryQuery, EndpointError
from mtasp.embedded.serving import bind_host

log = logging.getLogger("mtasp.directory")

TOKEN_METADATA = "authentication-token"
INQUIRE_TIMEOUT_S = 10.0
REGISTER_TIMEOUT_S = 30.0
CLIENT_ACTOR_HOST = "client"


class DirectoryError(Exception):
    """The Directory refused, found nothing, or could not be reached; the message says which."""


def grpc_address(endpoint: str) -> str:
    """``host:port`` of a ``grpc://host:port`` directory endpoint."""
    if not endpoint.lower().startswith("grpc://") or len(endpoint) <= len("grpc://"):
        raise EndpointError(f"Only gRPC endpoints are valid for the directory service (grpc://) [{endpoint}]")
    return endpoint[len("grpc://"):]


class DirectoryClient:
    """One channel to the Directory at ``endpoint`` (``grpc://host:port``)."""

    def __init__(self, endpoint: str, auth_token: str = "") -> None:
        self.endpoint = endpoint
        self.auth_token = auth_token
        self._channel = grpc.aio.insecure_channel(grpc_address(endpoint))
        self._stub = directory_pb2_grpc.DirectorySPStub(self._channel)

    async def close(self) -> None:
        await self._channel.close()

    def _metadata(self, token: str = "") -> tuple[tuple[str, str], ...]:
        token = token or self.auth_token
        return ((TOKEN_METADATA, token),) if token else ()

    async def register(self, request: directory_pb2.RegisterRequest,
                       timeout: float = REGISTER_TIMEOUT_S) -> tuple[int, str]:
        reply = await self._one_reply(self._stub.Register, request, timeout,
                                      directory_pb2.RegisterReply.OK, "registration")
        return reply.service_id, reply.secret

    async def deregister(self, service_id: int, secret: str, timeout: float = REGISTER_TIMEOUT_S) -> None:
        request = directory_pb2.DeregisterRequest(service_id=service_id, secret=secret)
        await self._one_reply(self._stub.Deregister, request, timeout,
                              directory_pb2.DeregisterReply.OK, "deregistration")

    async def _one_reply(self, call: Any, request: Any, timeout: float, ok: int, what: str) -> Any:
        """Send ``request`` on the stream ``call``; its one reply, or a :class:`DirectoryError`."""
        try:
            replies = [reply async for reply in call(
                iter([request]), metadata=self._metadata(), timeout=timeout, wait_for_ready=True)]
        except grpc.aio.AioRpcError as error:
            raise DirectoryError(f"directory {self.endpoint}: {_details(error)}") from None
        if len(replies) != 1 or replies[0].status != ok:
            message = replies[0].error_msg if replies else "no reply"
            raise DirectoryError(f"Service {what} failed [{message}]")
        return replies[0]

    async def inquire(self, request: directory_pb2.InquireRequest, token: str = "",
                      timeout: float = INQUIRE_TIMEOUT_S,
                      wait: bool = False) -> list[directory_pb2.FullServiceData]:
        try:
            return [reply.data async for reply in self._stub.Inquire(
                request, metadata=self._metadata(token), timeout=timeout, wait_for_ready=wait)]
        except grpc.aio.AioRpcError as error:
            raise DirectoryError(f"Failed to inquire from directory [{self.endpoint}]:"
                                 f" [{_details(error)}]") from None

    async def resolve(self, query: DiscoveryQuery) -> str | None:
        """The ``host:port`` of the newest healthy match (None for a client-actor registration)."""
        found = await self.inquire(query.request(), query.auth_token)
        if not found:
            raise DirectoryError(f"No service found in directory for [{query.url}] ({describe(query)})")
        endpoint = found[0].endpoint
        if endpoint.protocol == directory_pb2.ServiceEndpoint.COGMENT:
            if endpoint.host != CLIENT_ACTOR_HOST:
                raise DirectoryError(f"Unhandled endpoint from directory: [cogment://{endpoint.host}]")
            return None
        if endpoint.protocol == directory_pb2.ServiceEndpoint.GRPC_SSL:
            raise DirectoryError(f"[{query.url}] resolved to a service that requires SSL")
        if endpoint.port == 0:
            raise DirectoryError(f"Invalid address port (0) from directory for [{query.url}]")
        return f"{endpoint.host}:{endpoint.port}"


def describe(query: DiscoveryQuery) -> str:
    """What a query asks for, e.g. ``actor, __actor_class=student``."""
    if query.service_id:
        return f"service id {query.service_id}"
    words = [TYPE_NAMES.get(query.service_type, "any type")]
    return ", ".join(words + [f"{key}={value}" for key, value in query.properties.items()])


def _details(error: grpc.aio.AioRpcError) -> str:
    return error.details() or error.code().name


def default_registration_host() -> str:
    """The host the service is bound to; bound to every interface, this machine's address."""
    host = bind_host()
    return outbound_host() if host in ("0.0.0.0", "::", "") else host


def outbound_host() -> str:
    """This machine's address as others reach it (the official services' self-discovery)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect(("192.19.254.254", 65535))  # reserved for benchmarking: nothing is sent
            return probe.getsockname()[0]
        except OSError:
            return "127.0.0.1"


@dataclass
class RegistrationOptions:
    """The official ``--directory_*`` flags of a service."""

    endpoint: str = ""
    auth_token: str = ""
    host: str = ""
    properties: dict[str, str] = field(default_factory=dict)


class Registration:
    """A service's registration for its lifetime: :meth:`open` at start, :meth:`close` at stop."""

    def __init__(self, options: RegistrationOptions, service_type: int, port: int, version: str) -> None:
        self.options = options
        self.service_type = service_type
        self.port = port
        self.version = version
        self._registered: tuple[int, str] | None = None
        self._client: DirectoryClient | None = None

    async def open(self) -> None:
        if not self.options.endpoint:
            return
        self._client = DirectoryClient(self.options.endpoint, self.options.auth_token)
        properties = dict(self.options.properties)
        properties["__registration_source"] = "Self-Command_Line" if self.options.host else "Self-Implicit"
        properties["__version"] = self.version
        request = directory_pb2.RegisterRequest(
            endpoint=directory_pb2.ServiceEndpoint(protocol=directory_pb2.ServiceEndpoint.GRPC,
                                                   host=self.options.host or default_registration_host(),
                                                   port=self.port),
            details=directory_pb2.ServiceDetails(type=self.service_type, properties=properties))
        self._registered = await self._client.register(request)
        log.info("registered in the directory %s as service %d", self.options.endpoint, self._registered[0])

    async def close(self) -> None:
        if self._client is None:
            return
        if self._registered is not None:
            try:
                await self._client.deregister(*self._registered, timeout=10.0)
            except DirectoryError as error:
                log.debug("deregistration from %s failed: %s", self.options.endpoint, error)
        await self._client.close()
