"""Run the model registry as a real process and drive it with the real SDK (test helpers).

The registry is started with ``--port 0`` and reports the port it bound in its
"listening on HOST:PORT" log line, so tests never race for a port. The process itself is a
:class:`tests.helpers.services.ServiceProcess`: its output goes to a log file next to the archive.
"""

from __future__ import annotations

import asyncio
import itertools
import re
import signal
import subprocess
import sys
from collections.abc import Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import cogment
import cogment.api.model_registry_pb2_grpc as registry_grpc
import grpc
import pytest

from mtasp.spec.generated import cog_settings
from tests.helpers.services import ServiceProcess

T = TypeVar("T")

REGISTRY_COMMAND = [str(Path(sys.executable).with_name("mtasp")), "services", "model_registry"]
START_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 30.0
TEST_TIMEOUT_S = 120.0
_LISTENING = re.compile(r"model registry listening on (\S+):(\d+)")
_log_names = itertools.count(1)  # registries may share an archive (restarts): one log each


@dataclass
class RegistryProcess:
    """A running ``mtasp services model_registry`` and what it has logged so far."""

    service: ServiceProcess
    archive_dir: Path
    port: int

    @property
    def endpoint(self) -> str:
        return f"grpc://127.0.0.1:{self.port}"

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    @property
    def log(self) -> str:
        return self.service.log_text()

    def stop(self, sig: int = signal.SIGTERM) -> int:
        """Send ``sig`` and return the exit code (a test failure if it does not exit)."""
        self.service.signal(sig)
        try:
            return self.service.wait_exit(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.service.kill()
            pytest.fail(f"the model registry ignored signal {sig} for {STOP_TIMEOUT_S}s:\n{self.log}")

    def release(self) -> None:
        """Kill the process if it still runs, and close its log."""
        self.service.kill()
        self.service.stop()


def start_registry(archive_dir: Path, *args: str, env: dict[str, str] | None = None,
                   use_archive_flag: bool = True, extensions: str = "all") -> RegistryProcess:
    """Start the registry and wait (bounded) until it logs the port it listens on.

    ``extensions``: our differences from the official registry (most tests check ours; "" for
    the official rules)."""
    command = [*REGISTRY_COMMAND, "--port", "0", *args]
    if extensions:
        command += ["--mtasp_extensions", extensions]
    if use_archive_flag:
        command += ["--archive_dir", str(archive_dir)]
    service = ServiceProcess(f"model_registry-{next(_log_names)}", command, archive_dir.parent,
                             env={**(env or {}), "COGMENT_DIRECTORY_ENDPOINT": None})
    try:
        listening = service.wait_ready(lambda: _LISTENING.search(service.log_text()), START_TIMEOUT_S)
    except (RuntimeError, TimeoutError) as error:
        service.kill()
        service.stop()
        pytest.fail(f"the model registry did not start (exit code {service.process.returncode}):\n{error}")
    return RegistryProcess(service, archive_dir, int(listening.group(2)))


def run_async(coroutine: Coroutine[Any, Any, T], timeout_s: float = TEST_TIMEOUT_S) -> T:
    """Run one test's coroutine in a fresh event loop, with a bound on its duration."""
    return asyncio.run(asyncio.wait_for(coroutine, timeout_s))


async def sdk_registry(endpoint: str) -> Any:
    """The SDK's model registry client (``ModelRegistry`` of ``cogment.model_registry_v2``)."""
    context = cogment.Context(user_id="mtasp-tests", cog_settings=cog_settings, prometheus_registry=None)
    return await context.get_model_registry_v2(cogment.Endpoint(endpoint))


def raw_stub(channel: grpc.aio.Channel) -> registry_grpc.ModelRegistrySPStub:
    return registry_grpc.ModelRegistrySPStub(channel)
