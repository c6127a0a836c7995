"""``mtasp client directory|trial_datastore ...``: the official ``cogment client`` command line.

Flags, environment variables, defaults and printed lines follow ``packages/cli/cmd/client``
of cogment v2.22.0, so a script written for ``cogment client`` works with ``mtasp client``.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import re

from cogment.api import directory_pb2

from mtasp.commands.datastore_client import add_datastore_arguments, run_datastore
from mtasp.embedded.directory.client import DirectoryClient, DirectoryError
from mtasp.embedded.directory.endpoints import (
    SERVICE_TYPES,
    TYPE_NAMES,
    EndpointError,
    endpoint_url,
    parse_properties,
)
from mtasp.errors import UserError

DEFAULT_TIMEOUT = "30s"
DEFAULT_DIRECTORY = "grpc://localhost:9005"
# What the official client adds to every registration it makes.
REGISTRATION_PROPERTIES = {"__registration_source": "Cogment-Command_Line", "__version": "2.22.0"}
_DURATION = re.compile(r"(\d+(?:\.\d+)?)(ms|s|m|h)")
_UNITS = {"ms": 0.001, "s": 1.0, "m": 60.0, "h": 3600.0}


def parse_duration(text: str) -> float:
    """A Go duration (``30s``, ``1m30s``, ``500ms``) in seconds."""
    parts = _DURATION.findall(text)
    if not parts or "".join(number + unit for number, unit in parts) != text:
        raise UserError(f"--timeout: {text!r} is not a duration such as 30s, 2m or 500ms")
    return sum(float(number) * _UNITS[unit] for number, unit in parts)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--timeout", default=os.environ.get("COGMENT_CLIENT_TIMEOUT", DEFAULT_TIMEOUT),
                        help="timeout for the operation (env COGMENT_CLIENT_TIMEOUT, default 30s)")
    clients = parser.add_subparsers(dest="client", required=True, metavar="CLIENT")
    parser.add_argument("--console_output", choices=("text", "json"),
                        default=os.environ.get("COGMENT_CLIENT_CONSOLE_OUTPUT", "text"),
                        help="console output format (env COGMENT_CLIENT_CONSOLE_OUTPUT, default text)")
    directory = clients.add_parser("directory", help="run directory client")
    _add_directory_arguments(directory)
    datastore = clients.add_parser("trial_datastore", aliases=["datastore"],
                                   help="run trial datastore client")
    add_datastore_arguments(datastore)


def _add_directory_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--directory_endpoint",
                        default=os.environ.get("COGMENT_DIRECTORY_ENDPOINT") or DEFAULT_DIRECTORY,
                        help=f"Directory service gRPC endpoint (env COGMENT_DIRECTORY_ENDPOINT,"
                             f" default {DEFAULT_DIRECTORY})")
    parser.add_argument("--directory_authentication_token",
                        default=os.environ.get("COGMENT_DIRECTORY_AUTHENTICATION_TOKEN", ""),
                        help="authentication token (env COGMENT_DIRECTORY_AUTHENTICATION_TOKEN)")
    commands = parser.add_subparsers(dest="directory_command", required=True, metavar="COMMAND")
    types = ", ".join(SERVICE_TYPES)
    register = commands.add_parser("register", help="register a service in the Directory")
    register.add_argument("--host", default="", help="host of the service")
    register.add_argument("--port", type=int, default=0, help="TCP port of the service")
    register.add_argument("--protocol", default="grpc", help="'grpc' or 'cogment'")
    register.add_argument("--ssl_required", action="store_true", help="the service requires SSL")
    register.add_argument("--type", default="", help=f"type of service ({types})")
    register.add_argument("--properties", default="", help="properties, as 'name=value,name=value'")
    register.add_argument("--permanent", action="store_true",
                          help="no health checks; kept until deregistered")
    deregister = commands.add_parser("deregister", help="remove a service from the Directory")
    deregister.add_argument("--service_id", type=int, default=0, help="the service's id")
    deregister.add_argument("--secret", default="", help="the secret its registration gave")
    inquire = commands.add_parser("inquire", help="find services in the Directory")
    inquire.add_argument("--service_id", type=int, default=0, help="id of the service")
    inquire.add_argument("--type", default="", help=f"type of service ({types})")
    inquire.add_argument("--properties", default="", help="properties, as 'name=value,name=value'")
    commands.add_parser("WaitForReady", help="wait for the Directory to be ready and return")


def _service_type(text: str) -> int:
    if text == "":
        return directory_pb2.UNKNOWN_SERVICE
    if text not in SERVICE_TYPES:
        raise UserError(f"Invalid service name [{text}] (one of {', '.join(SERVICE_TYPES)})")
    return SERVICE_TYPES[text]


def _properties(text: str) -> dict[str, str]:
    try:
        return parse_properties(text)
    except ValueError as error:
        raise UserError(f"--properties: {error}") from None


def _register_request(args: argparse.Namespace) -> directory_pb2.RegisterRequest:
    protocols = {"grpc": directory_pb2.ServiceEndpoint.GRPC_SSL if args.ssl_required
                 else directory_pb2.ServiceEndpoint.GRPC, "cogment": directory_pb2.ServiceEndpoint.COGMENT}
    if args.protocol not in protocols:
        raise UserError(f"Invalid protocol [{args.protocol}] ('grpc' or 'cogment')")
    properties = {**_properties(args.properties), **REGISTRATION_PROPERTIES}
    return directory_pb2.RegisterRequest(
        endpoint=directory_pb2.ServiceEndpoint(protocol=protocols[args.protocol], host=args.host,
                                               port=args.port),
        details=directory_pb2.ServiceDetails(type=_service_type(args.type), properties=properties),
        permanent=args.permanent)


def _inquire_request(args: argparse.Namespace) -> directory_pb2.InquireRequest:
    if args.service_id:
        if args.type or args.properties:
            raise UserError("Can only inquire with a service ID or type/properties, not both")
        return directory_pb2.InquireRequest(service_id=args.service_id)
    return directory_pb2.InquireRequest(details=directory_pb2.ServiceDetails(
        type=_service_type(args.type), properties=_properties(args.properties)))


def _print_services(services: list[directory_pb2.FullServiceData]) -> None:
    print(f"[{len(services)}] Services found")
    for service in services:
        ssl = service.endpoint.protocol == directory_pb2.ServiceEndpoint.GRPC_SSL
        print(f"Service ID [{service.service_id}]")
        print(f"\tEndpoint [{endpoint_url(service.endpoint)}] SSL required [{str(ssl).lower()}]")
        print(f"\tType [{TYPE_NAMES.get(service.details.type, '')}]")
        print(f"\tPermanent [{str(service.permanent).lower()}]")
        for name, value in service.details.properties.items():
            print(f"\t[{name}] = [{value}]")


async def _directory(args: argparse.Namespace, timeout: float) -> None:
    client = DirectoryClient(args.directory_endpoint, args.directory_authentication_token)
    try:
        if args.directory_command == "register":
            service_id, secret = await client.register(_register_request(args), timeout)
            print(f"Service ID [{service_id}] \tSecret [{secret}]")
        elif args.directory_command == "deregister":
            await client.deregister(args.service_id, args.secret, timeout)
        elif args.directory_command == "inquire":
            _print_services(await client.inquire(_inquire_request(args), timeout=timeout, wait=True))
        else:
            await client.inquire(directory_pb2.InquireRequest(service_id=0), timeout=timeout, wait=True)
    finally:
        await client.close()


def run(args: argparse.Namespace) -> int:
    timeout = parse_duration(args.timeout)
    if args.client in ("trial_datastore", "datastore"):
        return run_datastore(args, timeout)
    try:
        asyncio.run(_directory(args, timeout))
    except EndpointError as error:
        raise UserError(f"--directory_endpoint: {error}") from None
    except DirectoryError as error:
        raise UserError(str(error)) from None
    return 0
