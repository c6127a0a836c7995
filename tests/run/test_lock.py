"""The run folder's lock (mtasp/run/lock.py): held, released cleanly, or left by a dead trainer."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from mtasp.errors import UserError
from mtasp.run import lock


def test_a_held_lock_names_its_process_and_a_clean_release_names_none(tmp_path: Path) -> None:
    assert lock.probe(tmp_path) is None
    fd = lock.hold(tmp_path, timeout_s=1.0)
    assert lock.probe(tmp_path) == lock.LockState(True, os.getpid())
    with pytest.raises(UserError, match=f"is in use: process {os.getpid()} holds .*stop that run before"):
        lock.check_not_running(tmp_path, "--overwrite")
    with pytest.raises(UserError, match=f"process {os.getpid()} holds"):
        lock.hold(tmp_path, timeout_s=0.2)
    lock.release(fd)
    assert lock.probe(tmp_path) == lock.LockState(False, None)
    lock.check_not_running(tmp_path, "--overwrite", note=pytest.fail)  # nothing to report


def test_a_lock_left_by_a_dead_trainer_is_reported_then_taken_over(tmp_path: Path) -> None:
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True)
    (tmp_path / lock.LOCK_FILE).write_text(dead.stdout)
    notes: list[str] = []
    lock.check_not_running(tmp_path, "--resume", note=notes.append)
    assert notes == [f"{tmp_path / lock.LOCK_FILE} was left by process {dead.stdout.strip()}, which is no "
                     "longer running (a trainer that died); taking it over"]
    lock.release(lock.hold(tmp_path, timeout_s=1.0))
