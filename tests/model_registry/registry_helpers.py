"""Run the model registry as a real process and drive it with the real SDK (test helpers).

The registry is started with ``--port 0`` and reports the port it bound in its
"listening on HOST:PORT" log line, so tests never race for a port. Process helpers are kept
here until they are folded into tests/helpers.
"""

from __future__ import annotations

import asyncio
import os
import re
import signal
import subprocess
import sys
import threading
from collections.abc import Coroutine
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import cogment
import cogment.api.model_registry_pb2_grpc as registry_grpc
import grpc
import pytest

from mtasp.spec.generated import cog_settings

T = TypeVar("T")

REGISTRY_COMMAND = [str(Path(sys.executable).with_name("mtasp")), "services", "model_registry"]
START_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 30.0
TEST_TIMEOUT_S = 120.0
_LISTENING = re.compile(r"model registry listening on (\S+):(\d+)")


@dataclass
class RegistryProcess:
    """A running ``mtasp services model_registry`` and what it has logged so far."""

    process: subprocess.Popen[str]
    archive_dir: Path
    port: int = 0
    log_lines: list[str] = field(default_factory=list)

    @property
    def endpoint(self) -> str:
        return f"grpc://127.0.0.1:{self.port}"

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    @property
    def log(self) -> str:
        return "".join(self.log_lines)

    def stop(self, sig: int = signal.SIGTERM) -> int:
        """Send ``sig`` and return the exit code (a test failure if it does not exit)."""
        if self.process.poll() is None:
            self.process.send_signal(sig)
        try:
            return self.process.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
            pytest.fail(f"the model registry ignored signal {sig} for {STOP_TIMEOUT_S}s:\n{self.log}")


def launch_registry(archive_dir: Path, *args: str, env: dict[str, str] | None = None,
                    use_archive_flag: bool = True) -> tuple[RegistryProcess, threading.Event]:
    """Start the registry process; the event is set once it listens or has exited."""
    command = [*REGISTRY_COMMAND, "--port", "0", *args]
    if use_archive_flag:
        command += ["--archive_dir", str(archive_dir)]
    full_env = {**os.environ, **(env or {})}
    full_env.pop("COGMENT_DIRECTORY_ENDPOINT", None)
    process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, text=True, env=full_env)
    registry = RegistryProcess(process, archive_dir)
    settled = threading.Event()

    def read_log() -> None:
        assert process.stderr is not None
        for line in process.stderr:
            registry.log_lines.append(line)
            match = _LISTENING.search(line)
            if match and not settled.is_set():
                registry.port = int(match.group(2))
                settled.set()
        settled.set()  # the process exited before listening

    threading.Thread(target=read_log, daemon=True).start()
    return registry, settled


def start_registry(archive_dir: Path, *args: str, env: dict[str, str] | None = None,
                   use_archive_flag: bool = True) -> RegistryProcess:
    """Start the registry and wait (bounded) until it listens."""
    registry, settled = launch_registry(archive_dir, *args, env=env, use_archive_flag=use_archive_flag)
    if not settled.wait(START_TIMEOUT_S) or registry.port == 0:
        registry.process.kill()
        registry.process.wait()
        pytest.fail(f"the model registry did not start (exit code {registry.process.returncode}):\n"
                    f"{registry.log}")
    return registry


def run_async(coroutine: Coroutine[Any, Any, T], timeout_s: float = TEST_TIMEOUT_S) -> T:
    """Run one test's coroutine in a fresh event loop, with a bound on its duration."""
    return asyncio.run(asyncio.wait_for(coroutine, timeout_s))


async def sdk_registry(endpoint: str) -> Any:
    """The SDK's model registry client (``ModelRegistry`` of ``cogment.model_registry_v2``)."""
    context = cogment.Context(user_id="mtasp-tests", cog_settings=cog_settings, prometheus_registry=None)
    return await context.get_model_registry_v2(cogment.Endpoint(endpoint))


def raw_stub(channel: grpc.aio.Channel) -> registry_grpc.ModelRegistrySPStub:
    return registry_grpc.ModelRegistrySPStub(channel)
