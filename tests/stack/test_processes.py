"""Process management details of the embedded stack: port hand-over, parent-death signal."""

from __future__ import annotations

import contextlib
import ctypes
import socket
import subprocess
import sys

import psutil
import pytest

from mtasp.config.run import load_run_config
from mtasp.stack import processes
from mtasp.stack.processes import Stack, die_with_parent, reserve_port
from tests.helpers.services import wait_until


def bindable(port: int) -> bool:
    with socket.socket() as stranger:
        try:
            stranger.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


def test_the_parent_death_signal_is_resolved_before_the_fork(monkeypatch):
    # preexec_fn runs in a child forked from a process with gRPC threads: loading a library
    # there (ctypes.CDLL) can deadlock on a lock a parent thread held at the fork.
    def no_loading_in_the_child(*args, **kwargs):
        raise AssertionError("ctypes.CDLL called in preexec_fn")

    monkeypatch.setattr(ctypes, "CDLL", no_loading_in_the_child)
    die_with_parent()


def test_a_child_started_with_it_dies_with_its_parent(tmp_path):
    # A parent that starts a sleeping child with die_with_parent, prints its pid and exits.
    script = ("import subprocess, sys\n"
              "from mtasp.stack.processes import die_with_parent\n"
              "child = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'], "
              "preexec_fn=die_with_parent)\n"
              "print(child.pid, flush=True)\n")
    parent = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    pid = int(parent.stdout.strip())
    with contextlib.suppress(psutil.NoSuchProcess):
        psutil.Process(pid).wait(20)
    assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == psutil.STATUS_ZOMBIE


def test_a_reserved_port_stays_taken_until_the_service_binds_it():
    reservation = reserve_port("127.0.0.1")
    assert not bindable(reservation.port)  # nobody else gets it meanwhile
    child = ("import asyncio, grpc\n"
             "from mtasp.embedded.serving import SERVER_OPTIONS, add_port\n"
             "async def main():\n"
             f"    print(add_port(grpc.aio.server(options=SERVER_OPTIONS), {reservation.port}))\n"
             "asyncio.run(main())\n")
    service = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, env=reservation.child_env(), pass_fds=reservation.pass_fds())
    reservation.close()  # as Stack._spawn does: the child's copy holds it now
    assert not bindable(reservation.port)
    out, err = service.communicate(timeout=60)
    assert service.returncode == 0, err
    assert int(out) == reservation.port


def test_the_stack_holds_every_chosen_port_until_its_service_is_spawned(tmp_path, monkeypatch):
    held: list[bool] = []

    def spawn(self, name, argv, reservation=None):
        ports = [int(url.rsplit(":", 1)[1]) for url in self.urls.values()]
        held.append(len(ports) == 5 and not any(bindable(port) for port in ports))
        raise RuntimeError("stop here")

    monkeypatch.setattr(Stack, "_spawn", spawn)
    stack = Stack(load_run_config("fetch-reach-quick"), tmp_path, "r1")
    with pytest.raises(RuntimeError, match="stop here"):
        stack.start()
    assert held == [True]
    assert processes.free_port  # still there for tests and tools that only need a number


# A service stand-in: on SIGTERM it notes its name in a shared log, then exits only once its
# tier-mate has had SIGTERM too (or gives up, status 3): stopped one at a time, it would never
# see that. Ready once its handler is in place.
STAND_IN = """
import pathlib, signal, sys, time
name, folder, mate = sys.argv[1], pathlib.Path(sys.argv[2]), sys.argv[3]
def on_term(*_):
    with open(folder / "stopped", "a") as log:
        log.write(name + "\\n")
    (folder / f"{name}.term").touch()
    deadline = time.monotonic() + 20
    while mate and not (folder / f"{mate}.term").exists():
        if time.monotonic() > deadline:
            sys.exit(3)
        time.sleep(0.01)
    sys.exit(0)
signal.signal(signal.SIGTERM, on_term)
(folder / f"{name}.ready").touch()
while True:
    signal.pause()
"""


def test_the_stack_stops_in_tiers_and_each_tier_together(tmp_path):
    mates = {"datalog": "", "actors": "environment", "environment": "actors",
             "orchestrator": "model_registry", "model_registry": "orchestrator", "directory": ""}
    stack = Stack(load_run_config("fetch-reach-quick"), tmp_path, "r1")
    for name in ["directory", "model_registry", "orchestrator", "environment", "actors", "datalog"]:
        process = subprocess.Popen([sys.executable, "-c", STAND_IN, name, str(tmp_path), mates[name]])
        stack.processes.append(processes.ServiceProcess(name, "", process, tmp_path / f"{name}.log"))
    try:
        wait_until(lambda: all((tmp_path / f"{name}.ready").exists() for name in mates), 60, "the stand-ins")
        codes = stack.stop()
    finally:
        for service in stack.processes:
            service.process.kill()
    assert codes == dict.fromkeys(mates, 0)
    order = (tmp_path / "stopped").read_text().split()
    assert [processes.stop_tier(name) for name in order] == [0, 1, 1, 2, 2, 3], order
    assert not stack.processes
