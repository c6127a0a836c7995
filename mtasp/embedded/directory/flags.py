"""The official ``--directory_*`` flags every Cogment service takes to register itself.

``--directory_endpoint`` (``COGMENT_DIRECTORY_ENDPOINT``), ``--directory_authentication_token``
(``COGMENT_DIRECTORY_AUTHENTICATION_TOKEN``), ``--directory_registration_host`` and
``--directory_registration_properties`` (``COGMENT_<SERVICE>_DIRECTORY_REGISTRATION_HOST`` /
``_PROPERTIES``), as in ``packages/cli/cmd/services/utils/directoryRegistration.go``.
"""

from __future__ import annotations

import argparse
import os

from mtasp.embedded.directory.client import RegistrationOptions, grpc_address
from mtasp.embedded.directory.endpoints import EndpointError, parse_properties
from mtasp.errors import UserError


def add_registration_arguments(parser: argparse.ArgumentParser, service: str) -> None:
    """``service`` is the official environment-variable infix, e.g. ``MODEL_REGISTRY``."""
    parser.add_argument("--directory_endpoint", default=os.environ.get("COGMENT_DIRECTORY_ENDPOINT", ""),
                        help="Directory service gRPC endpoint to register to"
                             " (env COGMENT_DIRECTORY_ENDPOINT)")
    parser.add_argument("--directory_authentication_token",
                        default=os.environ.get("COGMENT_DIRECTORY_AUTHENTICATION_TOKEN", ""),
                        help="authentication token for the Directory"
                             " (env COGMENT_DIRECTORY_AUTHENTICATION_TOKEN)")
    parser.add_argument("--directory_registration_host",
                        default=os.environ.get(f"COGMENT_{service}_DIRECTORY_REGISTRATION_HOST", ""),
                        help=f"host to register in the Directory (env"
                             f" COGMENT_{service}_DIRECTORY_REGISTRATION_HOST; default: the bound host, or"
                             " this machine's outbound address when bound to every interface)")
    parser.add_argument("--directory_registration_properties",
                        default=os.environ.get(f"COGMENT_{service}_DIRECTORY_REGISTRATION_PROPERTIES", ""),
                        help=f"properties to register, 'name=value,name=value'"
                             f" (env COGMENT_{service}_DIRECTORY_REGISTRATION_PROPERTIES)")


def registration_options(args: argparse.Namespace) -> RegistrationOptions:
    """The checked options; a bad endpoint or properties string is a :class:`UserError`."""
    if args.directory_endpoint:
        try:
            grpc_address(args.directory_endpoint)
        except EndpointError as error:
            raise UserError(f"--directory_endpoint: {error}") from None
    try:
        properties = parse_properties(args.directory_registration_properties)
    except ValueError as error:
        raise UserError(f"--directory_registration_properties: {error}") from None
    return RegistrationOptions(args.directory_endpoint, args.directory_authentication_token,
                               args.directory_registration_host, properties)
