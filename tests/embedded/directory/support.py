"""Starting ``mtasp services directory`` and running ``mtasp client directory`` in tests."""

from __future__ import annotations

import re
import subprocess
from dataclasses import dataclass
from pathlib import Path

from tests.helpers.services import REPO, VENV_BIN, ServiceProcess, free_port, port_open

CLIENT_TIMEOUT_S = 60


@dataclass
class Directory:
    process: ServiceProcess
    port: int
    persistence_file: Path

    @property
    def endpoint(self) -> str:
        return f"grpc://127.0.0.1:{self.port}"

    def client(self, *argv: str, token: str = "") -> subprocess.CompletedProcess:
        """``mtasp client directory --directory_endpoint=THIS ARGV...`` (its output, never raising)."""
        auth = [f"--directory_authentication_token={token}"] if token else []
        return subprocess.run([str(VENV_BIN / "mtasp"), "client", "--timeout=20s", "directory",
                               f"--directory_endpoint={self.endpoint}", *auth, *argv],
                              capture_output=True, text=True, timeout=CLIENT_TIMEOUT_S, cwd=REPO)

    def register(self, *argv: str, token: str = "") -> tuple[int, str]:
        done = self.client("register", *argv, token=token)
        assert done.returncode == 0, done.stderr
        found = re.fullmatch(r"Service ID \[(\d+)\] \tSecret \[(\w+)\]\n", done.stdout)
        assert found, done.stdout
        return int(found[1]), found[2]

    def inquire(self, *argv: str, token: str = "") -> str:
        done = self.client("inquire", *argv, token=token)
        assert done.returncode == 0, done.stderr
        return done.stdout


def start_directory(log_dir: Path, name: str = "directory", port: int | None = None,
                    persistence_file: Path | None = None, *extra: str) -> Directory:
    port = port or free_port()
    persistence_file = persistence_file or Path(log_dir) / f"{name}.data"
    argv = [str(VENV_BIN / "mtasp"), "services", "directory", f"--port={port}",
            f"--persistence_file={persistence_file}", *extra]
    process = ServiceProcess(name, argv, log_dir)
    process.wait_ready(lambda: port_open(port))
    return Directory(process, port, persistence_file)
