"""``mtasp services directory``: the flags and environment variables of ``cogment services directory``.

Each setting comes from its flag, else from the official environment variable, else from the
official default (``packages/cli/cmd/services/directory.go``).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import sys
from collections.abc import Callable
from typing import Any

from mtasp.embedded.directory.server import DirectoryOptions, serve
from mtasp.errors import UserError

# setting -> (environment variable, default, help)
SETTINGS: dict[str, tuple[str, object, str]] = {
    "port": ("COGMENT_DIRECTORY_PORT", 9005, "the port to listen on"),
    "grpc_reflection": ("COGMENT_DIRECTORY_GRPC_REFLECTION", False, "start the gRPC reflection server"),
    "registration_lag": ("COGMENT_DIRECTORY_REGISTRATION_LAG", 0,
                         "seconds an inquiry waits for a matching registration before finding none"),
    "persistence_file": ("COGMENT_DIRECTORY_PERSISTENCE_FILE", ".cogment-directory-data",
                         "file the registrations are saved to and reloaded from (empty: none)"),
    "load_balancing": ("COGMENT_DIRECTORY_LOAD_BALANCING", False,
                       "answer inquiries with the least loaded services, shuffled"),
    "check_on_inquire": ("COGMENT_DIRECTORY_CHECK_ON_INQUIRE", False,
                         "check the health of the matching services at each inquiry"),
    "force_permanent": ("COGMENT_DIRECTORY_FORCE_PERMANENT", False,
                        "make every registration permanent (no health checks)"),
    "log_level": ("COGMENT_LOG_LEVEL", "info", "off, error, warning, info, debug or trace"),
}
LOG_LEVELS = {"trace": logging.DEBUG, "debug": logging.DEBUG, "info": logging.INFO,
              "warning": logging.WARNING, "error": logging.ERROR, "off": logging.CRITICAL + 1}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags default to None, so that ``run`` can take the environment variable instead."""
    for name, (env, default, text) in SETTINGS.items():
        help_text = f"{text} (env {env}, default {default!r})"
        if isinstance(default, bool):
            parser.add_argument(f"--{name}", action="store_true", default=None, help=help_text)
        else:
            parser.add_argument(f"--{name}", type=type(default), default=None, help=help_text)


def parse_bool(text: str) -> bool:
    lowered = text.strip().lower()
    if lowered in ("1", "true", "yes", "on"):
        return True
    if lowered in ("0", "false", "no", "off", ""):
        return False
    raise ValueError("expected true or false")


def setting(args: argparse.Namespace, name: str,
            table: dict[str, tuple[str, object, str]] = SETTINGS) -> Any:
    """The flag's value, else the environment variable's (parsed like the default), else the default."""
    value = getattr(args, name)
    if value is not None:
        return value
    env, default, _ = table[name]
    text = os.environ.get(env)
    if text is None:
        return default
    parse: Callable[[str], object] = parse_bool if isinstance(default, bool) else type(default)
    try:
        return parse(text)
    except ValueError as error:
        raise UserError(f"environment variable {env}={text!r} is invalid: {error}") from None


def options_from_args(args: argparse.Namespace) -> DirectoryOptions:
    options = DirectoryOptions(**{name: setting(args, name) for name in SETTINGS if name != "log_level"})
    if not 0 <= options.port <= 65535:
        raise UserError(f"--port: {options.port} is not a port number (0..65535)")
    if options.registration_lag < 0:
        raise UserError(f"--registration_lag must be 0 or more seconds, not {options.registration_lag}")
    return options


def configure_logging(level: str) -> None:
    if level.lower() not in LOG_LEVELS:
        raise UserError(f"--log_level: {level!r} is not one of {', '.join(LOG_LEVELS)}")
    logging.basicConfig(level=LOG_LEVELS[level.lower()], stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("grpc").setLevel(max(LOG_LEVELS[level.lower()], logging.INFO))  # its debug is noise


def run(args: argparse.Namespace) -> int:
    configure_logging(str(setting(args, "log_level")))
    options = options_from_args(args)
    try:
        asyncio.run(serve(options))
    except OSError as error:
        raise UserError(f"directory: {error} (set it with --port or COGMENT_DIRECTORY_PORT)") from None
    return 0
