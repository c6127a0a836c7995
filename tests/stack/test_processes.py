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
