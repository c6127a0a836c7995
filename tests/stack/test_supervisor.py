"""Stopping the launcher: interrupted once, given its grace period, then killed."""

from __future__ import annotations

import signal
import subprocess
import sys

from mtasp.stack import supervisor
from mtasp.stack.supervisor import stop_launcher

# A launcher stand-in: says it is ready, then ignores SIGINT (or not) and waits.
LAUNCHER = ("import signal, sys, time\n"
            "if sys.argv[1] == 'stubborn': signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
            "print('ready', flush=True)\n"
            "time.sleep(60)\n")


def launcher(kind: str) -> subprocess.Popen:
    process = subprocess.Popen([sys.executable, "-c", LAUNCHER, kind], stdout=subprocess.PIPE, text=True)
    assert process.stdout.readline().strip() == "ready"
    return process


def test_an_interrupted_launcher_exits_on_its_own():
    process = launcher("polite")
    stop_launcher(process)
    assert process.returncode in (1, -signal.SIGINT)  # KeyboardInterrupt, not a kill


def test_a_launcher_that_does_not_stop_in_its_grace_period_is_killed(monkeypatch):
    monkeypatch.setattr(supervisor, "LAUNCHER_GRACE_S", 0.2)
    process = launcher("stubborn")
    stop_launcher(process)
    assert process.returncode == -signal.SIGKILL


def test_after_a_ctrl_c_the_launcher_is_not_interrupted_twice(monkeypatch):
    monkeypatch.setattr(supervisor, "LAUNCHER_GRACE_S", 0.2)
    process = launcher("polite")
    stop_launcher(process, interrupted=True)  # it "already got" the SIGINT: only waited for, then killed
    assert process.returncode == -signal.SIGKILL
