"""``mtasp services orchestrator``: the official ``cogment services orchestrator`` command line.

Flags and environment variables are the official ones, so a launch script works with either
executable. ``--directory_endpoint`` resolves ``cogment://discover`` endpoints and registers the
orchestrator; TLS and the web proxy are not supported: their flags are refused, not ignored.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import sys

import grpc
from cogment.api import common_pb2, directory_pb2, orchestrator_pb2_grpc

from mtasp.embedded.directory.client import DirectoryClient, DirectoryError, Registration
from mtasp.embedded.directory.flags import add_registration_arguments, registration_options
from mtasp.embedded.directory.options import parse_bool
from mtasp.embedded.orchestrator.client_actors import ClientActorServicer
from mtasp.embedded.orchestrator.extensions import EXTENSIONS, parse_extensions
from mtasp.embedded.orchestrator.lifecycle import TrialLifecycleServicer
from mtasp.embedded.orchestrator.params import ParamsError, load_default_params
from mtasp.embedded.orchestrator.prometheus import PrometheusMetrics
from mtasp.embedded.orchestrator.server import COGMENT_VERSION, GRPC_OPTIONS, Orchestrator
from mtasp.embedded.serving import (
    SERVER_OPTIONS,
    StopSignal,
    add_health,
    add_port,
    bind_host,
    serve_until_signal,
)
from mtasp.embedded.status_file import StatusFile
from mtasp.errors import UserError

# flag -> (environment variables, in priority order; default; help)
_FLAGS: dict[str, tuple[tuple[str, ...], object, str]] = {
    "lifecycle_port": (("COGMENT_LIFECYCLE_PORT", "TRIAL_LIFECYCLE_PORT"), 9000,
                       "port of the trial lifecycle service (controllers)"),
    "actor_port": (("COGMENT_ACTOR_PORT", "TRIAL_ACTOR_PORT"), 9000,
                   "port of the client actor service (may equal --lifecycle_port)"),
    "params": (("COGMENT_DEFAULT_PARAMS_FILE",), "",
               "YAML file whose 'trial_params' are the defaults of trials started with a config"),
    "pre_trial_hooks": (("COGMENT_PRE_TRIAL_HOOKS",), "",
                        "comma-separated grpc:// endpoints of the pre-trial hooks, called in order"),
    "status_file": (("COGMENT_STATUS_FILE",), "", "file that gets I, R and T as the status changes"),
    "gc_frequency": (("COGMENT_GC_FREQUENCY",), 10, "number of trial starts between garbage collections"),
    "prometheus_port": (("COGMENT_ORCHESTRATOR_PROMETHEUS_PORT", "PROMETHEUS_PORT"), 0,
                        "port serving Prometheus metrics (0: none)"),
    "log_level": (("COGMENT_LOG_LEVEL",), "info", "off, error, warning, info, debug or trace"),
    "mtasp_extensions": (("MTASP_ORCHESTRATOR_EXTENSIONS",), "",
                         "our differences from the official orchestrator to turn on: all, or names among "
                         + ", ".join(EXTENSIONS) + " (default: none, the official behaviour)"),
    "directory_auto_register": (("COGMENT_ORCHESTRATOR_DIRECTORY_AUTO_REGISTER",), "true",
                                "register the orchestrator in --directory_endpoint (false or 0: do not)"),
}
_UNSUPPORTED = ("private_key", "root_cert", "trust_chain", "actor_web_port")


def _default(flag: str) -> object:
    variables, default, _ = _FLAGS[flag]
    for variable in variables:
        if os.environ.get(variable):
            return os.environ[variable]
    return default


def add_arguments(parser: argparse.ArgumentParser) -> None:
    for flag, (variables, default, help_text) in _FLAGS.items():
        kind = int if isinstance(default, int) else str
        repeatable = flag == "pre_trial_hooks"  # like the official string slice: repeat or comma-separate
        parser.add_argument(f"--{flag}", type=kind, action="append" if repeatable else "store",
                            default=None if repeatable else _default(flag),
                            help=f"{help_text} (env: {', '.join(variables)}; default: {default!r})")
    for flag in _UNSUPPORTED:
        parser.add_argument(f"--{flag}", default=None, help=argparse.SUPPRESS)
    add_registration_arguments(parser, "ORCHESTRATOR")


def _hooks(values: list[str] | None) -> list[str]:
    values = values or [str(_default("pre_trial_hooks"))]
    return [url.strip() for value in values for url in value.split(",") if url.strip()]


def _check_ports(args: argparse.Namespace) -> None:
    for flag in ("lifecycle_port", "actor_port", "prometheus_port", "gc_frequency"):
        value = int(getattr(args, flag))
        if not 0 <= value <= 65535:
            raise UserError(f"--{flag}: {value} is not a port number (0..65535)")
        setattr(args, flag, value)
    if args.lifecycle_port == 0 or args.actor_port == 0:
        raise UserError("--lifecycle_port and --actor_port must be given (0 is not a port to serve on)")


def run(args: argparse.Namespace) -> int:
    for flag in _UNSUPPORTED:
        if getattr(args, flag):
            raise UserError(f"--{flag} is not supported by the embedded orchestrator (no TLS, no web proxy)")
    _check_ports(args)
    args.mtasp_extensions = parse_extensions(str(args.mtasp_extensions))
    level = args.log_level.lower()
    logging.basicConfig(level={"off": logging.CRITICAL + 10, "trace": logging.DEBUG}.get(
        level, getattr(logging, level.upper(), logging.INFO)), stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    default_params = load_default_params(args.params)
    hooks = _hooks(args.pre_trial_hooks)
    status = StatusFile(args.status_file)
    status.write("I")
    try:
        asyncio.run(_serve(args, default_params, hooks, status))
    finally:
        status.write("T")
        status.close()
    return 0


def _auto_register(args: argparse.Namespace) -> bool:
    try:
        return parse_bool(str(args.directory_auto_register))
    except ValueError:
        raise UserError(f"--directory_auto_register: {args.directory_auto_register!r} is not true or false"
                        ) from None


def _registrations(args: argparse.Namespace) -> list[Registration]:
    """The orchestrator's two registrations (client actors, lifecycle), as the official one makes."""
    options = registration_options(args)
    if not options.endpoint or not _auto_register(args):
        return []
    return [Registration(options, kind, port, COGMENT_VERSION) for kind, port in (
        (directory_pb2.CLIENT_ACTOR_CONNECTION_SERVICE, args.actor_port),
        (directory_pb2.TRIAL_LIFE_CYCLE_SERVICE, args.lifecycle_port))]


async def _register(registrations: list[Registration]) -> None:
    for registration in registrations:
        try:
            await registration.open()
        except DirectoryError as error:
            logging.getLogger("mtasp.orchestrator").error("directory registration failed: %s", error)


async def _serve(args: argparse.Namespace, default_params: common_pb2.TrialParams, hooks: list[str],
                 status: StatusFile) -> None:
    prometheus = PrometheusMetrics()
    registrations = _registrations(args)
    directory = (DirectoryClient(args.directory_endpoint, args.directory_authentication_token)
                 if args.directory_endpoint else None)
    try:
        orchestrator = Orchestrator(default_params, hooks, args.gc_frequency, prometheus, directory,
                                    args.mtasp_extensions)
    except ParamsError as error:
        raise UserError(f"--pre_trial_hooks: {error}") from None
    stop = StopSignal()  # before add_port: see StopSignal
    server = grpc.aio.server(options=GRPC_OPTIONS + SERVER_OPTIONS)  # a taken port is refused, not shared
    orchestrator_pb2_grpc.add_TrialLifecycleSPServicer_to_server(TrialLifecycleServicer(orchestrator), server)
    orchestrator_pb2_grpc.add_ClientActorSPServicer_to_server(ClientActorServicer(orchestrator), server)
    add_health(server, ("cogmentAPI.TrialLifecycleSP", "cogmentAPI.ClientActorSP"))
    try:
        add_port(server, args.lifecycle_port, option="--lifecycle_port")
        if args.actor_port != args.lifecycle_port:
            add_port(server, args.actor_port, option="--actor_port")
    except OSError as error:
        raise UserError(str(error)) from None
    if args.prometheus_port:
        prometheus.serve(args.prometheus_port, bind_host())
    orchestrator.start()

    registering: list[asyncio.Task] = []

    def started() -> None:
        status.write("R")
        logging.getLogger("mtasp.orchestrator").info(
            "orchestrator serving on %s: lifecycle port %d, actor port %d", bind_host(),
            args.lifecycle_port, args.actor_port)
        registering.append(asyncio.get_running_loop().create_task(_register(registrations)))

    async def stopped() -> None:
        for task in registering:
            task.cancel()
        await asyncio.gather(*(registration.close() for registration in registrations))
        await orchestrator.shutdown()

    await serve_until_signal(server, stop, on_stop=stopped, on_started=started)
