"""``cogment://discover`` URLs: what they ask the Directory for.

The grammar follows the official orchestrator's parser (``endpoint.cpp``):
``cogment://discover[/PATH][?name=value&name=value]``, case-insensitive in scheme, host and
path, where PATH names a service type (``actor``, ``environment``, ``datalog``, ``prehook``,
``lifecycle``, ``actservice``, ``datastore``, ``modelregistry``, ``directory``) or is
``service?__id=N`` for one registration. With no path, the caller supplies the type and the
properties from its context (an actor slot adds ``__actor_class`` and ``__implementation``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from cogment.api import directory_pb2

DISCOVER_PREFIX = "cogment://discover"
ACTOR_CLASS_PROPERTY = "__actor_class"
IMPLEMENTATION_PROPERTY = "__implementation"
SERVICE_ID_PROPERTY = "__id"
AUTH_TOKEN_PROPERTY = "__authentication-token"

# URL path -> service type (and the CLI's type names, which are the same words)
SERVICE_TYPES: dict[str, int] = {
    "actor": directory_pb2.ACTOR_SERVICE,
    "environment": directory_pb2.ENVIRONMENT_SERVICE,
    "prehook": directory_pb2.PRE_HOOK_SERVICE,
    "datalog": directory_pb2.DATALOG_SERVICE,
    "lifecycle": directory_pb2.TRIAL_LIFE_CYCLE_SERVICE,
    "actservice": directory_pb2.CLIENT_ACTOR_CONNECTION_SERVICE,
    "datastore": directory_pb2.DATASTORE_SERVICE,
    "modelregistry": directory_pb2.MODEL_REGISTRY_SERVICE,
    "directory": directory_pb2.DIRECTORY_SERVICE,
    "other": directory_pb2.OTHER_SERVICE,
}
TYPE_NAMES: dict[int, str] = {value: name for name, value in SERVICE_TYPES.items()}
# The gRPC service a directory health check asks for Status (None: a plain TCP check).
GRPC_SERVICES: dict[int, str] = {
    directory_pb2.ACTOR_SERVICE: "cogmentAPI.ServiceActorSP",
    directory_pb2.ENVIRONMENT_SERVICE: "cogmentAPI.EnvironmentSP",
    directory_pb2.PRE_HOOK_SERVICE: "cogmentAPI.TrialHooksSP",
    directory_pb2.DATALOG_SERVICE: "cogmentAPI.DatalogSP",
    directory_pb2.TRIAL_LIFE_CYCLE_SERVICE: "cogmentAPI.TrialLifecycleSP",
    directory_pb2.CLIENT_ACTOR_CONNECTION_SERVICE: "cogmentAPI.ClientActorSP",
    directory_pb2.DATASTORE_SERVICE: "cogmentAPI.TrialDatastoreSP",
    directory_pb2.MODEL_REGISTRY_SERVICE: "cogmentAPI.ModelRegistrySP",
    directory_pb2.DIRECTORY_SERVICE: "cogmentAPI.DirectorySP",
}


class EndpointError(ValueError):
    """A malformed ``cogment://discover`` URL; the message quotes it."""


@dataclass(frozen=True)
class DiscoveryQuery:
    """What to inquire: a service type and properties, or one service id."""

    url: str
    service_type: int = directory_pb2.UNKNOWN_SERVICE
    properties: dict[str, str] = field(default_factory=dict)
    service_id: int = 0
    auth_token: str = ""

    @property
    def is_context(self) -> bool:
        """No path: the caller adds the type and properties (see :meth:`with_context`)."""
        return self.service_type == directory_pb2.UNKNOWN_SERVICE and not self.service_id

    def with_context(self, service_type: int, **properties: str) -> DiscoveryQuery:
        """A context query completed with the type and the non-empty ``properties``."""
        if not self.is_context:
            return self
        merged = {**self.properties, **{key: value for key, value in properties.items() if value}}
        return DiscoveryQuery(self.url, service_type, merged, 0, self.auth_token)

    def request(self) -> directory_pb2.InquireRequest:
        if self.service_id:
            return directory_pb2.InquireRequest(service_id=self.service_id)
        return directory_pb2.InquireRequest(details=directory_pb2.ServiceDetails(
            type=self.service_type, properties=self.properties))


def is_discovery(url: str) -> bool:
    lower = url.lower()
    return lower == DISCOVER_PREFIX or lower.startswith((DISCOVER_PREFIX + "/", DISCOVER_PREFIX + "?"))


def parse_discovery(url: str) -> DiscoveryQuery:
    """Parse a ``cogment://discover...`` URL; raise :class:`EndpointError` when malformed."""
    if not is_discovery(url):
        raise EndpointError(f"Not a discovery endpoint (must start with '{DISCOVER_PREFIX}'): [{url}]")
    rest = url[len(DISCOVER_PREFIX):]
    path, _, query = rest.lstrip("/").partition("?")
    properties, token = _parse_query(query, url)
    path = path.lower()
    if not path:
        return DiscoveryQuery(url, properties=properties, auth_token=token)
    if path == "service":
        return DiscoveryQuery(url, service_id=_service_id(properties, url), auth_token=token)
    if path not in SERVICE_TYPES or path == "other":
        raise EndpointError(f"Unknown endpoint path ('service', 'actor', 'environment', etc): [{url}]")
    return DiscoveryQuery(url, SERVICE_TYPES[path], properties, 0, token)


def _parse_query(query: str, url: str) -> tuple[dict[str, str], str]:
    properties: dict[str, str] = {}
    token = ""
    for item in filter(None, query.split("&")):
        name, _, value = item.partition("=")
        if not name:
            raise EndpointError(f"Empty property name in endpoint query: [{url}]")
        if name == AUTH_TOKEN_PROPERTY:
            token = value
        else:
            properties[name] = value
    return properties, token


def _service_id(properties: dict[str, str], url: str) -> int:
    extra = set(properties) - {SERVICE_ID_PROPERTY}
    if extra:
        raise EndpointError(f"Invalid endpoint service path property [{sorted(extra)[0]}] (only"
                            f" [{SERVICE_ID_PROPERTY}] and [{AUTH_TOKEN_PROPERTY}] allowed): [{url}]")
    text = properties.get(SERVICE_ID_PROPERTY, "")
    if not text:
        raise EndpointError(f"Endpoint Service path must have an `id` property: [{url}]")
    if not text.isdigit() or int(text) >= 2**64:
        raise EndpointError(f"Invalid service ID [{text}] in endpoint [{url}]")
    return int(text)


def parse_properties(text: str) -> dict[str, str]:
    """The official CLI's ``name=value,name=value`` form (a bare name has an empty value)."""
    result: dict[str, str] = {}
    for item in text.split(","):
        parts = item.strip().split("=")
        if len(parts) > 2:
            raise ValueError(f"Invalid property format [{item}]")
        name = parts[0].strip()
        if not name:
            if len(parts) == 1:
                continue
            raise ValueError(f"Empty property name [{item}]")
        result[name] = parts[1].strip() if len(parts) == 2 else ""
    return result


def endpoint_url(endpoint: directory_pb2.ServiceEndpoint) -> str:
    """``grpc://host:port`` (or ``cogment://client``) for a registered endpoint."""
    scheme = "cogment" if endpoint.protocol == directory_pb2.ServiceEndpoint.COGMENT else "grpc"
    port = f":{endpoint.port}" if endpoint.port else ""
    return f"{scheme}://{endpoint.host}{port}"
