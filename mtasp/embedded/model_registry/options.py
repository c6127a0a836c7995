"""``mtasp services model_registry``, with the flags and environment variables of the official one.

Each setting comes from its flag, else from the official environment variable, else from the
official default.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from mtasp.embedded.directory.flags import add_registration_arguments, registration_options
from mtasp.embedded.model_registry.registry import EXTENSIONS
from mtasp.embedded.model_registry.server import (
    DEFAULT_SENT_VERSION_CHUNK_SIZE,
    MAX_SENT_VERSION_CHUNK_SIZE,
    RegistryOptions,
    serve,
)
from mtasp.embedded.model_registry.storage import ArchiveError
from mtasp.embedded.serving import parse_extensions
from mtasp.errors import UserError

T = TypeVar("T")

# setting -> (environment variable of the official registry, default)
# setting -> (its environment variable, its default as that variable would spell it)
SETTINGS: dict[str, tuple[str, str]] = {
    "port": ("COGMENT_MODEL_REGISTRY_PORT", "9002"),
    "archive_dir": ("COGMENT_MODEL_REGISTRY_ARCHIVE_DIR", ".cogment/model_registry"),
    "cache_max_items": ("COGMENT_MODEL_REGISTRY_VERSION_CACHE_MAX_ITEMS", "100"),
    # Ours (the official registry bounds its cache by count only): 100 models of 200 MB fit no memory.
    "cache_max_bytes": ("MTASP_MODEL_REGISTRY_VERSION_CACHE_MAX_BYTES", str(1 << 30)),
    "archive_keep_last": ("MTASP_MODEL_REGISTRY_ARCHIVE_KEEP_LAST", "0"),
    "archive_keep_every": ("MTASP_MODEL_REGISTRY_ARCHIVE_KEEP_EVERY", "0"),
    "sent_version_chunk_size": ("COGMENT_MODEL_REGISTRY_SENT_MODEL_VERSION_DATA_CHUNK_SIZE",
                                str(DEFAULT_SENT_VERSION_CHUNK_SIZE)),
    "grpc_reflection": ("COGMENT_MODEL_REGISTRY_GRPC_REFLECTION", "false"),
    "log_level": ("COGMENT_LOG_LEVEL", "info"),
    "mtasp_extensions": ("MTASP_MODEL_REGISTRY_EXTENSIONS", ""),
}

LOG_LEVELS = {"trace": logging.DEBUG, "debug": logging.DEBUG, "info": logging.INFO,
              "warning": logging.WARNING, "error": logging.ERROR, "off": logging.CRITICAL + 1}


def _help(text: str, setting: str) -> str:
    env, default = SETTINGS[setting]
    return f"{text} (env {env}, default {default})"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the flags; defaults are None so that the environment can fill them in ``run``."""
    parser.add_argument("--port", type=int, help=_help("the port to listen on, 0 for any free one", "port"))
    parser.add_argument("--archive_dir", help=_help("the folder of the archived (stored) versions, created"
                                                    " if missing", "archive_dir"))
    parser.add_argument("--cache_max_items", type=int,
                        help=_help("how many versions the memory cache holds before evicting the least"
                                   " recently used; published versions live only there", "cache_max_items"))
    parser.add_argument("--cache_max_bytes", type=int,
                        help=_help("how many bytes of version data the memory cache holds before evicting the"
                                   " least recently used (0: no bound)", "cache_max_bytes"))
    parser.add_argument("--archive_keep_last", type=int,
                        help=_help("archive retention: keep the last K archived versions of each model (and"
                                   " those of --archive_keep_every), remove the others; 0 keeps everything",
                                   "archive_keep_last"))
    parser.add_argument("--archive_keep_every", type=int,
                        help=_help("archive retention: also keep every N-th version (0: none)",
                                   "archive_keep_every"))
    parser.add_argument("--sent_version_chunk_size", type=int,
                        help=_help(f"the size in bytes of the data chunks sent to clients, at most"
                                   f" {MAX_SENT_VERSION_CHUNK_SIZE}", "sent_version_chunk_size"))
    parser.add_argument("--grpc_reflection", action="store_true", default=None,
                        help=_help("serve gRPC reflection", "grpc_reflection"))
    parser.add_argument("--log_level", choices=sorted(LOG_LEVELS), help=_help("the log level", "log_level"))
    parser.add_argument("--mtasp_extensions", help=_help(
        "our differences from the official registry to turn on: all, or names among "
        + ", ".join(EXTENSIONS) + " (default: none, the official rules)", "mtasp_extensions"))
    add_registration_arguments(parser, "MODEL_REGISTRY")


def _setting(args: argparse.Namespace, name: str, parse: Callable[[str], T]) -> T:
    value = getattr(args, name)
    if value is not None:
        return value
    env, default = SETTINGS[name]
    text = os.environ.get(env)
    if text is None or text == "":
        return parse(default)
    try:
        return parse(text)
    except ValueError as error:
        raise UserError(f"environment variable {env}={text!r} is invalid: {error}") from error


def _parse_bool(text: str) -> bool:
    lowered = text.strip().lower()
    if lowered in ("1", "true", "yes", "on"):
        return True
    if lowered in ("0", "false", "no", "off"):
        return False
    raise ValueError("expected true or false")


def _parse_log_level(text: str) -> str:
    if text.lower() not in LOG_LEVELS:
        raise ValueError(f"expected one of {', '.join(sorted(LOG_LEVELS))}")
    return text.lower()


def options_from_args(args: argparse.Namespace) -> RegistryOptions:
    """Resolve flags, environment and defaults into checked :class:`RegistryOptions`."""
    options = RegistryOptions(
        port=_setting(args, "port", int),
        archive_dir=Path(_setting(args, "archive_dir", str)),
        cache_max_items=_setting(args, "cache_max_items", int),
        cache_max_bytes=_setting(args, "cache_max_bytes", int),
        archive_keep_last=_setting(args, "archive_keep_last", int),
        archive_keep_every=_setting(args, "archive_keep_every", int),
        sent_version_chunk_size=_setting(args, "sent_version_chunk_size", int),
        grpc_reflection=_setting(args, "grpc_reflection", _parse_bool),
        extensions=parse_extensions(str(_setting(args, "mtasp_extensions", str)), EXTENSIONS),
    )
    if not 0 <= options.port <= 65535:
        raise UserError(f"--port must be between 0 and 65535, not {options.port}")
    if options.cache_max_items < 1:
        raise UserError(f"--cache_max_items must be at least 1, not {options.cache_max_items}")
    for flag in ("cache_max_bytes", "archive_keep_last", "archive_keep_every"):
        if getattr(options, flag) < 0:
            raise UserError(f"--{flag} must be at least 0, not {getattr(options, flag)}")
    if not 1 <= options.sent_version_chunk_size <= MAX_SENT_VERSION_CHUNK_SIZE:
        raise UserError(f"--sent_version_chunk_size must be between 1 and {MAX_SENT_VERSION_CHUNK_SIZE} bytes"
                        f" (the Cogment SDK receives messages of at most 4 MiB),"
                        f" not {options.sent_version_chunk_size}")
    return options


def run(args: argparse.Namespace) -> int:
    """Serve until SIGINT/SIGTERM; bad settings, archive or port raise :class:`UserError`."""
    logging.basicConfig(level=LOG_LEVELS[_setting(args, "log_level", _parse_log_level)], stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    options = options_from_args(args)
    try:
        asyncio.run(serve(options, registration_options(args)))
    except ArchiveError as error:
        raise UserError(f"model registry archive: {error}") from error
    except OSError as error:
        raise UserError(f"model registry: {error}") from error
    return 0
