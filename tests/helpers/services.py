"""Start service subprocesses, wait for them with bounded timeouts, and stop them.

Generic on purpose: any test that runs a real process (an orchestrator, an SDK app, a
training service) uses these, so every wait is bounded and every process is reaped.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from mtasp.stack.processes import free_port as free_port  # re-exported: the tests take it from here
from mtasp.stack.processes import terminate

REPO = Path(__file__).resolve().parents[2]
VENV_BIN = REPO / ".venv" / "bin"
POLL_S = 0.02


def wait_until(condition: Callable[[], object], timeout: float, what: str) -> object:
    """Poll ``condition`` until it returns something truthy; raise TimeoutError after ``timeout``."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(POLL_S)


def port_open(port: int, host: str = "127.0.0.1") -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


class ServiceProcess:
    """A subprocess whose output goes to a log file (read it when a test fails)."""

    def __init__(self, name: str, argv: list[str], log_dir: Path,
                 env: dict[str, str | None] | None = None) -> None:
        """``env`` is added to this process's environment; a ``None`` value unsets the variable."""
        self.name = name
        self.argv = argv
        self.log_path = Path(log_dir) / f"{name}.log"
        merged = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        full_env = {key: value for key, value in merged.items() if value is not None}
        self._log = self.log_path.open("w")
        self.process = subprocess.Popen(argv, stdout=self._log, stderr=subprocess.STDOUT, env=full_env,
                                        cwd=REPO, start_new_session=True)

    @property
    def pid(self) -> int:
        return self.process.pid

    def alive(self) -> bool:
        return self.process.poll() is None

    def log_text(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def wait_ready(self, condition: Callable[[], object], timeout: float = 60.0) -> object:
        """Wait for ``condition`` (and return its value), failing early (with the log) if the process dies."""
        def ready() -> object:
            if not self.alive():
                raise RuntimeError(f"{self.name} exited with {self.process.returncode}:\n{self.log_text()}")
            return condition()
        try:
            return wait_until(ready, timeout, f"{self.name} to be ready")
        except TimeoutError as error:
            raise TimeoutError(f"{error}\n--- {self.name} log ---\n{self.log_text()}") from None

    def signal(self, sig: int) -> None:
        if self.alive():
            self.process.send_signal(sig)

    def wait_exit(self, timeout: float) -> int:
        return self.process.wait(timeout)

    def kill(self) -> None:
        """SIGKILL, no goodbye: what a crash looks like to the peers."""
        if self.alive():
            self.process.kill()
        self.process.wait(10)

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGTERM, then SIGKILL if it does not exit within ``timeout``."""
        code = terminate(self.process, timeout)
        self._log.close()
        return code


def python_script(path: Path | str, *args: str) -> list[str]:
    """argv running ``path`` with the project's interpreter."""
    return [str(VENV_BIN / "python") if (VENV_BIN / "python").exists() else sys.executable, str(path), *args]
