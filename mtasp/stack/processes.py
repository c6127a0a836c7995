"""The embedded stack: start the run's services as processes, wait for them, stop them in order.

``mtasp train`` starts, for every service whose endpoint the config leaves empty, one
process bound to 127.0.0.1 on a free port (picked by the OS and held for the service until it
binds it: :class:`PortReservation`), with its output in ``RUN/logs/NAME.log``:

========================  ==========================================================
model registry            ``python -P -m mtasp services model_registry --port P --archive_dir RUN/registry``
orchestrator              ``python -P -m mtasp services orchestrator --lifecycle_port P --actor_port P``
environment               ``python -P -m mtasp.app.environment --port P``
actors                    ``python -P -m mtasp.app.actors --port P --model-registry URL``
trainer (datalog)         ``python -P -m mtasp.app.trainer --port P --run-dir RUN --run-id ID
                          --model-registry URL``
========================  ==========================================================

``-P`` keeps the working directory off ``sys.path`` (:func:`python_module`): a ``trainer.py``
or ``concurrent.py`` where ``mtasp train`` runs replaces nothing.

A service is ready when its gRPC port accepts a connection; one that exits or does not
get ready within ``services.startup_timeout_s`` stops the start-up with a
:class:`~mtasp.errors.UserError` quoting the end of its log. Services run in their own
process groups, so a Ctrl-C reaches the launcher (which terminates its trials) and not
them; :meth:`Stack.stop` then stops them in tiers, the trainer first (it drains its trials and
writes its results) and the services of a tier together, with SIGTERM, then SIGKILL after
``services.stop_timeout_s``.

Every service dies with the process that started it (Linux ``PR_SET_PDEATHSIG``), so a
``kill -9`` of ``mtasp train`` leaves no orphan writing to the run folder; while it runs,
:mod:`mtasp.stack.supervisor` restarts a dead environment or actor service (:meth:`Stack.restart`).
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import grpc

from mtasp.atomic import atomic_write
from mtasp.config.run import RunConfig
from mtasp.embedded.serving import PROBE_CHANNEL_OPTIONS, RESERVED_FD_ENV
from mtasp.errors import ERROR_FD_VARIABLE, UserError
from mtasp.stack.discovery import DISCOVER, wait_registered
from mtasp.stack.official import official_services

LOG_DIR = "logs"
SERVICES_FILE = "services.json"
TIMINGS_FILE = "timings.json"
LAUNCHER_STATS_FILE = "launcher_stats.json"  # written by the launcher (mtasp.app.orchestrator)
PR_SET_PDEATHSIG = 1
READY_POLL_S = 0.25  # the longest a dead service goes unnoticed while we wait on its port


def _resolve_prctl() -> Callable[..., int] | None:
    """libc's ``prctl``, looked up once in the parent (None where there is none: not Linux)."""
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _resolve_prctl()


def die_with_parent() -> None:
    """In a child, before exec: be SIGKILLed when the parent dies (Linux; elsewhere a no-op).

    It runs between fork and exec of a process with gRPC threads, so it only calls the
    ``prctl`` resolved at import: loading a library there could deadlock on a lock that a
    parent thread held at the fork.
    """
    if _PRCTL is not None:
        _PRCTL(PR_SET_PDEATHSIG, signal.SIGKILL)


def stop_on_sigint_or_sigterm() -> None:
    """Make SIGINT a Ctrl-C and SIGTERM one Ctrl-C (however many come), in a process run by ``asyncio.run``.

    SIGINT is how the supervisor and Compose stop the launcher and the intern. Python leaves a
    SIGINT that the process inherited as ignored (a job started with ``&`` by a script, ``nohup``)
    ignored, and ``asyncio.run`` then installs no Ctrl-C handling: the stop request did nothing,
    and the run went on to its end. The request is ours, so it is taken whatever was inherited.
    """
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, _sigterm_as_ctrl_c)


def _sigterm_as_ctrl_c(signum: int, frame: object) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    os.kill(os.getpid(), signal.SIGINT)  # asyncio.run's own Ctrl-C handling: cancel the run, clean up


def python_module(module: str) -> list[str]:
    """argv running ``python -m module`` so that the working directory cannot shadow any module.

    ``python -m`` puts the working directory first on ``sys.path``: a ``trainer.py`` or a
    ``concurrent.py`` there would replace the project's or the standard library's. ``-P``
    (Python >= 3.11) leaves it out; the project comes from its installation.
    """
    return [sys.executable, "-P", "-m", module]


def free_port(host: str = "127.0.0.1") -> int:
    """A port free on ``host`` a moment ago (the OS picks it); a service's port: :func:`reserve_port`."""
    with socket.socket() as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]


@dataclass
class PortReservation:
    """A port the OS picked, held by a bound socket until the service that gets it binds it.

    The socket goes to the service's process (``pass_fds``, ``MTASP_RESERVED_PORT_FD``), which
    closes it right before it binds (:func:`mtasp.embedded.serving.add_port`): no other process
    can take the port in between (no check-then-bind race across the start-up).
    """

    sock: socket.socket
    port: int

    def child_env(self, env: dict[str, str] | None = None) -> dict[str, str]:
        return {**(os.environ if env is None else env), RESERVED_FD_ENV: str(self.sock.fileno())}

    def pass_fds(self) -> tuple[int, ...]:
        return (self.sock.fileno(),)

    def close(self) -> None:
        self.sock.close()


def reserve_port(host: str = "127.0.0.1") -> PortReservation:
    """Bind port 0 on ``host`` and keep it: see :class:`PortReservation`."""
    sock = socket.socket()
    sock.bind((host, 0))
    sock.set_inheritable(True)
    return PortReservation(sock, sock.getsockname()[1])


def terminate(process: subprocess.Popen, timeout_s: float, sig: int = signal.SIGTERM,
              signalled: bool = False) -> int:
    """Send ``sig`` to ``process`` if it runs (unless it was ``signalled`` already), then SIGKILL
    it if it does not exit within ``timeout_s``; its exit status."""
    if process.poll() is None:
        if not signalled:
            process.send_signal(sig)
        try:
            process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(10)
    return process.returncode


@dataclass
class ServiceProcess:
    name: str
    url: str
    process: subprocess.Popen
    log_path: Path
    argv: list[str] = field(default_factory=list)
    restarts: int = 0
    error_pipe: int | None = None  # the read end of the pipe its fatal error comes through

    def last_words(self) -> str:
        """What the (dead) service said through its error pipe (:func:`mtasp.errors.tell_parent`)."""
        if self.error_pipe is None:
            return ""
        os.set_blocking(self.error_pipe, False)
        try:
            lines = os.read(self.error_pipe, 65536).decode(errors="replace").strip().splitlines()
            return lines[-1] if lines else ""
        except BlockingIOError:
            return ""
        finally:
            self.close_error_pipe()

    def log_tail(self, lines: int = 15) -> str:
        try:
            text = self.log_path.read_text(errors="replace").rstrip().splitlines()
        except OSError:
            return "(no log)"
        return "\n".join(text[-lines:]) or "(empty log)"

    def close_error_pipe(self) -> None:
        if self.error_pipe is not None:
            os.close(self.error_pipe)
            self.error_pipe = None


def stop_together(services: list[ServiceProcess], timeout_s: float) -> dict[str, int]:
    """SIGTERM to every one of ``services`` at once, then SIGKILL to any still running after
    ``timeout_s`` (one deadline for all): the stop takes the slowest one's time, not the sum."""
    for service in services:
        if service.process.poll() is None:
            service.process.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + timeout_s
    codes = {}
    for service in services:
        left = max(deadline - time.monotonic(), 0.0)
        codes[service.name] = terminate(service.process, left, signalled=True)
        service.close_error_pipe()
    return codes


class Stack:
    """The services of one run; endpoints of services started elsewhere are passed through."""

    def __init__(self, config: RunConfig, run_dir: Path, run_id: str, host: str = "127.0.0.1",
                 resume: bool = False) -> None:
        self.config = config
        self.resume = resume  # the trainer continues the run from its checkpoint
        self.run_dir = Path(run_dir)
        self.run_id = run_id
        self.host = host
        self.processes: list[ServiceProcess] = []
        self.urls = {name: getattr(config.services, name) for name in
                     ("model_registry", "orchestrator", "environment", "actors", "datalog")}
        self.directory = config.services.directory  # with services.discover; empty: started here
        self.timings = StackTimings()
        self.ready = False  # every service spawn() started accepts connections (wait_ready)

    def start(self) -> dict[str, str]:
        """:meth:`spawn` the missing services, then :meth:`wait_ready`; the launcher's endpoints."""
        urls = self.spawn()
        self.wait_ready()
        return urls

    def spawn(self) -> dict[str, str]:
        """Start the missing services, all at once; the launcher's endpoints (:meth:`launcher_endpoints`).

        Every port is chosen first, so each service is told its peers' endpoints up front;
        the services that need the registry (actors, trainer) wait for it themselves.
        """
        self.timings.spawned_at = time.time()
        ports = {name: reserve_port(self.host) for name, url in self.urls.items() if not url}
        for name, reservation in ports.items():
            self.urls[name] = f"grpc://{self.host}:{reservation.port}"
        try:
            if self.config.services.discover and not self.directory:
                self._start_directory()
            for name, reservation in ports.items():
                self._spawn(name, self._argv(name, reservation.port), self._handed(name, reservation))
            self._write_services_file()
        except BaseException:
            self.stop()
            raise
        finally:
            for reservation in ports.values():
                reservation.close()  # idempotent: the started services hold their own copies
        return self.launcher_endpoints()

    def wait_ready(self) -> None:
        """Wait until every service :meth:`spawn` started accepts connections (and, with
        ``services.discover``, is in the directory); a service that does not stops them all."""
        try:
            for service in self.processes:
                self._wait_ready(service, service.url.removeprefix("grpc://"))
                self.timings.ready_by_service_s[service.name] = time.time() - self.timings.spawned_at
            if self.config.services.discover:
                spawned = [s.name for s in self.processes if s.name != "directory"]
                wait_registered(self.directory, spawned, self.config.services.startup_timeout_s)
            self.timings.ready_s = time.time() - self.timings.spawned_at
            self.ready = True
        except BaseException:
            self.stop()
            raise

    def _handed(self, name: str, reservation: PortReservation) -> PortReservation | None:
        """The reservation to hand over; none for the official executable, which binds the port
        itself and knows nothing of ours (so the reservation is released just before it starts)."""
        if self.config.services.cogment and name in ("model_registry", "orchestrator"):
            reservation.close()
            return None
        return reservation

    def launcher_endpoints(self) -> dict[str, str]:
        """What the launcher is told: the endpoints, or ``cogment://discover`` for those started here
        when the services find each other through the directory (:func:`launcher_env` names it)."""
        if not self.config.services.discover:
            return dict(self.urls)
        return {name: DISCOVER if not getattr(self.config.services, name) else url
                for name, url in self.urls.items() if name != "directory"}

    def launcher_env(self) -> dict[str, str]:
        """The launcher's environment: the directory, for the SDK's discovery."""
        if not self.config.services.discover:
            return dict(os.environ)
        return {**os.environ, "COGMENT_DIRECTORY_ENDPOINT": self.directory}

    def _start_directory(self) -> None:
        """The run's own directory (no persistence file: a resumed run registers afresh)."""
        reservation = reserve_port(self.host)
        self.directory = f"grpc://{self.host}:{reservation.port}"
        self.urls["directory"] = self.directory
        argv = [*self._cogment_services(), "directory", "--port", str(reservation.port),
                "--persistence_file=", "--log_level", "warning"]
        self._spawn("directory", argv, None if self.config.services.cogment else reservation)
        reservation.close()
        self._wait_ready(self.processes[-1], self.directory.removeprefix("grpc://"))

    def _write_services_file(self) -> None:
        """``RUN/services.json``: every endpoint, and the pid and log of the services started here."""
        started = {s.name: {"pid": s.process.pid, "log": str(s.log_path)} for s in self.processes}
        services = {name: {"url": url, **started.get(name, {"pid": None, "log": None})}
                    for name, url in self.urls.items()}
        atomic_write(self.run_dir / SERVICES_FILE, (json.dumps(services, indent=2) + "\n").encode())

    def _argv(self, name: str, port: int) -> list[str]:
        services, registry = self.config.services, self.urls["model_registry"]
        mtasp = self._cogment_services()
        directory: list[str] = []
        if services.discover:
            directory = ["--directory_endpoint", self.directory]
            registry = DISCOVER if not services.model_registry else registry
        return {
            "model_registry": [*mtasp, "model_registry", "--port", str(port),
                               "--archive_dir", str(self.run_dir / "registry"), *directory,
                               *self._extensions(), *self._retention()],
            "orchestrator": [*mtasp, "orchestrator", "--lifecycle_port", str(port), "--actor_port", str(port),
                             "--log_level", "warning", *directory, *self._extensions()],
            "environment": [*python_module("mtasp.app.environment"), "--port", str(port),
                            "--workers", str(services.environment_workers)],
            "actors": [*python_module("mtasp.app.actors"), "--port", str(port), "--model-registry", registry,
                       "--workers", str(services.actor_workers)],
            "datalog": [*python_module("mtasp.app.trainer"), "--port", str(port),
                        "--run-dir", str(self.run_dir), "--run-id", self.run_id, "--model-registry", registry,
                        *(["--resume"] if self.resume else [])],
        }[name]

    def _retention(self) -> list[str]:
        kept = self.config.checkpoint
        return ["--archive_keep_last", str(kept.keep_last_versions),
                "--archive_keep_every", str(kept.keep_every_version)]

    def _cogment_services(self) -> list[str]:
        """``cogment services`` (``services.cogment``, the official executable) or ``mtasp services``."""
        if self.config.services.cogment:
            return official_services(self.config.services.cogment)
        return [*python_module("mtasp"), "services"]

    def _extensions(self) -> list[str]:
        """Our differences from the official orchestrator and registry: on unless
        ``services.semantics: official`` or the official executable runs them (which has none)."""
        if self.config.services.cogment or self.config.services.semantics != "embedded":
            return []
        return ["--mtasp_extensions", "all"]

    def _spawn(self, name: str, argv: list[str], reservation: PortReservation | None = None) -> None:
        """Start service ``name``, handing it its reserved port if it has one (a restart has none)."""
        log_path = self.run_dir / LOG_DIR / f"{name}.log"
        log_path.parent.mkdir(parents=True, exist_ok=True)
        error_read, error_write = os.pipe()
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "MTASP_BIND_HOST": self.host,
               ERROR_FD_VARIABLE: str(error_write)}
        if self.config.services.discover and name != "directory":
            env["COGMENT_DIRECTORY_ENDPOINT"] = self.directory  # the SDK services register there
        if reservation is not None:
            env = reservation.child_env(env)
        passed = (error_write, *(reservation.pass_fds() if reservation else ()))
        try:
            with log_path.open("ab") as log:
                process = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env,
                                           stdin=subprocess.DEVNULL, start_new_session=True,
                                           preexec_fn=die_with_parent, pass_fds=passed)
        except BaseException:
            os.close(error_read)
            raise
        finally:
            os.close(error_write)
        if reservation is not None:
            reservation.close()  # the service holds it now
        self.processes.append(ServiceProcess(name, self.urls[name], process, log_path, argv,
                                             error_pipe=error_read))

    def dead(self) -> list[ServiceProcess]:
        """The services started here that have exited."""
        return [service for service in self.processes if service.process.poll() is not None]

    def restart(self, service: ServiceProcess) -> ServiceProcess:
        """Start a dead service again (same port, same arguments) and wait until it is ready."""
        self.processes.remove(service)
        service.last_words()  # closes its error pipe
        self._spawn(service.name, service.argv)
        fresh = self.processes[-1]
        fresh.restarts = service.restarts + 1
        self._write_services_file()
        self._wait_ready(fresh, fresh.url.removeprefix("grpc://"))
        return fresh

    def _wait_ready(self, service: ServiceProcess, address: str) -> None:
        timeout = self.config.services.startup_timeout_s
        deadline = time.monotonic() + timeout
        with grpc.insecure_channel(address, options=PROBE_CHANNEL_OPTIONS) as channel:
            ready = grpc.channel_ready_future(channel)
            while True:
                try:
                    ready.result(timeout=READY_POLL_S)
                    return
                except grpc.FutureTimeoutError:
                    pass
                if service.process.poll() is not None:
                    said = service.last_words()  # its own one-line error, if it gave one
                    raise UserError(f"the {service.name} service exited with status "
                                    f"{service.process.returncode} while starting: {said}" if said else
                                    f"the {service.name} service exited with status "
                                    f"{service.process.returncode} while starting; its log "
                                    f"({service.log_path}) ends with:\n{service.log_tail()}")
                if time.monotonic() > deadline:
                    raise UserError(f"the {service.name} service did not accept connections on {address} "
                                    f"within {timeout:.0f} s; its log ({service.log_path}) ends with:\n"
                                    f"{service.log_tail()}")

    def stop(self) -> dict[str, int]:
        """Stop the services started here, tier by tier (:data:`STOP_TIERS`); their exit statuses.

        The services of a tier are stopped together, each within ``services.stop_timeout_s``.
        """
        codes = {}
        for tier in sorted({stop_tier(service.name) for service in self.processes}):
            began = time.perf_counter()
            services = [s for s in self.processes if stop_tier(s.name) == tier]
            codes.update(stop_together(services, self.config.services.stop_timeout_s))
            self.timings.stop_s["+".join(s.name for s in services)] = time.perf_counter() - began
        self.processes.clear()
        return codes


@dataclass
class StackTimings:
    """How long the services took to start and to stop (``RUN/timings.json``, :func:`write_timings`)."""

    spawned_at: float = 0.0   # Unix time the first service was spawned
    ready_s: float = 0.0      # until every service spawned here accepted connections
    # service -> until it accepted connections (checked in start order, so a service checked
    # after a slower one reads that one's time)
    ready_by_service_s: dict[str, float] = field(default_factory=dict)
    stop_s: dict[str, float] = field(default_factory=dict)  # each tier's stop, in stop order


def _rounded(seconds: dict[str, float]) -> dict[str, float]:
    return {name: round(took, 3) for name, took in seconds.items()}


def write_timings(run_dir: Path, timings: StackTimings, first_trial_at: float) -> None:
    """``RUN/timings.json``: the services' start-up, the first trial's start and the stop, in seconds.

    ``first_trial_at`` is the launcher's Unix time (``launcher_stats.json``), so the start-up
    reads across processes: from spawning the services to the first trial the orchestrator started.
    """
    first_trial_s = round(first_trial_at - timings.spawned_at, 3) if first_trial_at else None
    document = {"services_ready_s": round(timings.ready_s, 3), "first_trial_s": first_trial_s,
                "stop_s": round(sum(timings.stop_s.values()), 3),
                "ready_by_service_s": _rounded(timings.ready_by_service_s),
                "stop_tiers_s": _rounded(timings.stop_s)}
    atomic_write(run_dir / TIMINGS_FILE, (json.dumps(document, indent=2) + "\n").encode())


STOP_TIERS = (("datalog",), ("actors", "environment"), ("orchestrator", "model_registry"), ("directory",))
"""The order :meth:`Stack.stop` stops the services in: the trainer first (it drains its trials and
writes its results); then the orchestrator's and the registry's clients, so that none of them logs
a lost connection; then those two; the directory last (the others deregister from it)."""


def stop_tier(name: str) -> int:
    """The index of service ``name`` in :data:`STOP_TIERS` (another service: with the clients)."""
    return next((index for index, tier in enumerate(STOP_TIERS) if name in tier), 1)
