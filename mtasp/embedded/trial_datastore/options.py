"""``mtasp services trial_datastore``: the flags and variables of ``cogment services trial_datastore``.

``--port`` (``COGMENT_TRIAL_DATASTORE_PORT``, 9003), ``--grpc_reflection``,
``--memory_storage_max_samples_size`` (``COGMENT_TRIAL_DATASTORE_MEMORY_STORAGE_MAX_SAMPLE_SIZE``,
1 GiB), ``--file_storage [PATH]`` (``COGMENT_TRIAL_DATASTORE_FILE_STORAGE_PATH``; the bare flag
means ``.cogment/trial_datastore.db``: a file store instead of the memory one), and the
directory registration flags (``COGMENT_TRIAL_DATASTORE_DIRECTORY_*``).
"""

from __future__ import annotations

import argparse
import asyncio
import os

from mtasp.embedded.directory.flags import add_registration_arguments, registration_options
from mtasp.embedded.directory.options import LOG_LEVELS, configure_logging, parse_bool
from mtasp.embedded.trial_datastore.server import DatastoreOptions, serve
from mtasp.embedded.trial_datastore.store import DEFAULT_MAX_SAMPLES_SIZE
from mtasp.errors import UserError

DEFAULT_FILE_STORAGE = ".cogment/trial_datastore.db"


def _env_int(name: str, default: int) -> int:
    text = os.environ.get(name, "")
    try:
        return int(text) if text else default
    except ValueError:
        raise UserError(f"environment variable {name}={text!r} is invalid: expected an integer") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--port",
        type=int,
        default=None,
        help="the port to listen on (env COGMENT_TRIAL_DATASTORE_PORT, default 9003)",
    )
    parser.add_argument(
        "--grpc_reflection",
        action="store_true",
        default=None,
        help="start the gRPC reflection server (env COGMENT_TRIAL_DATASTORE_GRPC_REFLECTION)",
    )
    parser.add_argument(
        "--memory_storage_max_samples_size",
        type=int,
        default=None,
        help="bytes of samples the memory store holds before dropping those of the least"
        " recently used ended trials (env COGMENT_TRIAL_DATASTORE_MEMORY_STORAGE_MAX_SAMPLE_SIZE,"
        f" default {DEFAULT_MAX_SAMPLES_SIZE})",
    )
    parser.add_argument(
        "--file_storage",
        nargs="?",
        const=DEFAULT_FILE_STORAGE,
        default=None,
        metavar="PATH",
        help="use a file store at PATH (bare flag: .cogment/trial_datastore.db) instead of the"
        " memory store (env COGMENT_TRIAL_DATASTORE_FILE_STORAGE_PATH)",
    )
    parser.add_argument(
        "--log_level",
        default=os.environ.get("COGMENT_LOG_LEVEL", "info"),
        choices=sorted(LOG_LEVELS),
        help="the log level (env COGMENT_LOG_LEVEL)",
    )
    add_registration_arguments(parser, "TRIAL_DATASTORE")


def options_from_args(args: argparse.Namespace) -> DatastoreOptions:
    port = args.port if args.port is not None else _env_int("COGMENT_TRIAL_DATASTORE_PORT", 9003)
    if not 0 <= port <= 65535:
        raise UserError(f"--port: {port} is not a port number (0..65535)")
    size = args.memory_storage_max_samples_size
    if size is None:
        size = _env_int("COGMENT_TRIAL_DATASTORE_MEMORY_STORAGE_MAX_SAMPLE_SIZE", DEFAULT_MAX_SAMPLES_SIZE)
    if size < 0:
        raise UserError(f"--memory_storage_max_samples_size must be 0 or more bytes, not {size}")
    reflection = args.grpc_reflection
    if reflection is None:
        try:
            reflection = parse_bool(os.environ.get("COGMENT_TRIAL_DATASTORE_GRPC_REFLECTION", ""))
        except ValueError:
            raise UserError(
                "environment variable COGMENT_TRIAL_DATASTORE_GRPC_REFLECTION: expected true or false"
            ) from None
    file_storage = args.file_storage or os.environ.get("COGMENT_TRIAL_DATASTORE_FILE_STORAGE_PATH", "")
    return DatastoreOptions(port, reflection, size, file_storage)


def run(args: argparse.Namespace) -> int:
    configure_logging(args.log_level)
    options = options_from_args(args)
    try:
        asyncio.run(serve(options, registration_options(args)))
    except ValueError as error:  # a file that is not a trial datastore file
        raise UserError(f"--file_storage: {error}") from None
    except OSError as error:
        raise UserError(
            f"trial datastore: {error} (set the port with --port or COGMENT_TRIAL_DATASTORE_PORT)"
        ) from None
    return 0
