"""Trial parameters: the default params file, endpoint resolution and StartTrial's checks.

Error texts follow the official orchestrator (``trial.cpp``, ``directory.cpp``) so that a
script matching on them behaves the same against both.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import yaml
from cogment.api import common_pb2, directory_pb2
from google.protobuf import json_format

from mtasp.embedded.directory.endpoints import (
    ACTOR_CLASS_PROPERTY,
    IMPLEMENTATION_PROPERTY,
    TYPE_NAMES,
    DiscoveryQuery,
    EndpointError,
    parse_discovery,
)
from mtasp.errors import UserError

DEFAULT_ENVIRONMENT_NAME = "env"
MIN_BUFFERED_TICKS = 2
CLIENT_ACTOR_ENDPOINT = "cogment://client"
_DEPRECATED_CLIENT_ENDPOINT = "client"


class ParamsError(Exception):
    """Trial parameters that the orchestrator refuses; StartTrial reports the message."""


@dataclass(frozen=True)
class Endpoint:
    """A gRPC ``host:port`` address, the client-actor marker, or a query for the Directory."""

    address: str | None  # None for a client actor slot (and for a query not yet resolved)
    query: DiscoveryQuery | None = None  # cogment://discover...: resolved by discovery.py

    @property
    def is_client(self) -> bool:
        return self.address is None and self.query is None


# The services the orchestrator connects to; a discovery path naming another is refused.
_CONNECTED_TYPES = (directory_pb2.ACTOR_SERVICE, directory_pb2.ENVIRONMENT_SERVICE,
                    directory_pb2.DATALOG_SERVICE, directory_pb2.PRE_HOOK_SERVICE)


def load_default_params(path: str | None) -> common_pb2.TrialParams:
    """Read the ``trial_params:`` section of a YAML file (``--params``) into TrialParams."""
    params = common_pb2.TrialParams()
    if not path:
        return params
    file = Path(path)
    try:
        document = yaml.safe_load(file.read_text()) or {}
    except OSError as error:
        raise UserError(f"--params: cannot read {file}: {error.strerror}") from error
    except yaml.YAMLError as error:
        raise UserError(f"--params: {file} is not valid YAML: {error}") from error
    if not isinstance(document, dict):
        raise UserError(f"--params: {file} must hold a mapping with a 'trial_params' key")
    section = document.get("trial_params")
    if section is None:
        return params
    try:
        json_format.ParseDict(section, params)
    except json_format.ParseError as error:
        raise UserError(f"--params: {file}: bad 'trial_params': {error}") from error
    return params


def resolve_endpoint(url: str) -> Endpoint:
    """Parse ``grpc://host:port``, ``cogment://client`` or ``cogment://discover...``."""
    if any(char.isspace() for char in url):
        raise ParamsError(f"Malformed URL (cannot contain spaces) [{url}]")
    lower = url.lower()
    for scheme in ("grpc:", "cogment:"):
        if lower.startswith(scheme) and not lower[len(scheme):].startswith("//"):
            raise ParamsError(f"Malformed URL (scheme must be followed by '://') [{url}]")
    if lower.startswith("grpc://"):
        address = url[len("grpc://"):]
        if not address:
            raise ParamsError(f"Missing address in gRPC endpoint [{url}]")
        return Endpoint(address)
    if not lower.startswith("cogment://"):
        if not url:
            raise ParamsError("Invalid empty endpoint")
        raise ParamsError(f"Unknown endpoint scheme (must be 'grpc' or 'cogment'): [{url}]")
    return _cogment_endpoint(url, lower[len("cogment://"):])


def _cogment_endpoint(url: str, host: str) -> Endpoint:
    """A ``cogment://HOST`` endpoint: the client-actor marker, or a query for the Directory."""
    if host == "client":
        return Endpoint(None)
    if host.startswith("client"):
        raise ParamsError(f"Invalid client actor special endpoint (should not have a path): [{url}]")
    if host == "discover" or host.startswith(("discover/", "discover?")):
        return Endpoint(None, _discovery_query(url))
    raise ParamsError(f"Unknown endpoint host (must be 'discover' or 'client'): [{url}]")


def _discovery_query(url: str) -> DiscoveryQuery:
    try:
        query = parse_discovery(url)
    except EndpointError as error:
        raise ParamsError(str(error)) from None
    if query.service_type not in _CONNECTED_TYPES and not query.is_context and not query.service_id:
        name = TYPE_NAMES[query.service_type]
        if query.service_type == directory_pb2.DIRECTORY_SERVICE:
            raise ParamsError(f"The orchestrator cannot request another directory: [{url}]")
        raise ParamsError(f"The orchestrator does not connect to '{name}' services: [{url}]")
    return query


def _resolve_or_discover(url: str, service_type: int, **context: str) -> Endpoint:
    """An empty endpoint means ``cogment://discover``, completed from the trial's context."""
    endpoint = resolve_endpoint(url or "cogment://discover")
    if endpoint.query is not None:
        return Endpoint(None, endpoint.query.with_context(service_type, **context))
    return endpoint


@dataclass(frozen=True)
class PlannedParams:
    """TrialParams with defaults applied, plus the endpoints they name, discovery ones unresolved
    (``orchestrator.discovery.resolve_trial`` makes :class:`CheckedParams` of them)."""

    params: common_pb2.TrialParams
    environment: Endpoint
    actors: tuple[Endpoint, ...]
    datalog: Endpoint | None


@dataclass(frozen=True)
class CheckedParams:
    """TrialParams with defaults applied, plus the addresses of the services they name."""

    params: common_pb2.TrialParams
    environment: str             # the environment's gRPC address (it cannot be a client)
    actors: tuple[Endpoint, ...]  # resolved: an address, or the client-actor marker
    datalog: str | None          # the datalog's gRPC address, if the trial has one


def check_params(params: common_pb2.TrialParams) -> PlannedParams:
    """Apply StartTrial's defaults to ``params`` (in place) and check it; raise ParamsError."""
    if not params.environment.name:
        params.environment.name = DEFAULT_ENVIRONMENT_NAME
    if params.nb_buffered_ticks < MIN_BUFFERED_TICKS:
        params.nb_buffered_ticks = MIN_BUFFERED_TICKS
    datalog = None
    if params.datalog.endpoint:
        try:
            datalog = _resolve_or_discover(params.datalog.endpoint, directory_pb2.DATALOG_SERVICE)
        except ParamsError as error:
            raise ParamsError(f"Datalog endpoint error: [{error}]") from None
        if datalog.is_client:
            raise ParamsError("Datalog endpoint resolved to 'client'")
    env_name = params.environment.name
    try:
        environment = _resolve_or_discover(params.environment.endpoint, directory_pb2.ENVIRONMENT_SERVICE,
                                           **{IMPLEMENTATION_PROPERTY: params.environment.implementation})
    except ParamsError as error:
        raise ParamsError(f"Environment [{env_name}] endpoint error: [{error}]") from None
    if environment.is_client:
        raise ParamsError(f"Environment [{env_name}] endpoint resolved to 'client'")
    return PlannedParams(params, environment, _check_actors(params, env_name), datalog)


def _check_actors(params: common_pb2.TrialParams, env_name: str) -> tuple[Endpoint, ...]:
    if not params.actors:
        raise ParamsError("No Actor defined in parameters")
    seen: set[str] = set()
    endpoints = []
    for actor in params.actors:
        name, actor_class = actor.name, actor.actor_class
        if not name or not actor_class:
            raise ParamsError(f"Actor [{name}] not fully defined in parameters: "
                              f"name [{name}] actor_class [{actor_class}]")
        if name == env_name:
            raise ParamsError(f"Actor name cannot be the same as environment name [{env_name}]")
        if actor.endpoint == _DEPRECATED_CLIENT_ENDPOINT:
            endpoints.append(Endpoint(None))
        else:
            try:
                endpoints.append(_resolve_or_discover(
                    actor.endpoint, directory_pb2.ACTOR_SERVICE,
                    **{ACTOR_CLASS_PROPERTY: actor_class, IMPLEMENTATION_PROPERTY: actor.implementation}))
            except ParamsError as error:
                raise ParamsError(f"Actor [{name}] endpoint error: [{error}]") from None
        if name in seen:
            raise ParamsError(f"Actor name is not unique [{name}]")
        seen.add(name)
    return tuple(endpoints)
