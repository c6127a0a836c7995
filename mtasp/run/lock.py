"""The run folder's lock: one trainer at a time writes a run folder.

The trainer (the Cogment service, or ``mtasp local``'s loop) holds an exclusive ``flock`` on
``RUN/.trainer.lock`` while it runs and keeps
its pid in the file; a clean exit empties the file. The kernel drops the lock with the
process however it ends, so:

* a held lock means a live trainer: ``mtasp train``/``mtasp local`` ``--overwrite`` and
  ``--resume`` refuse the folder, naming that process, and ``mtasp experiment run`` leaves
  such a cell to the sitting that runs it;
* an unheld lock that still names a pid was left by a trainer that died: it is reported,
  then taken over.
"""

from __future__ import annotations

import fcntl
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from mtasp.errors import UserError

LOCK_FILE = ".trainer.lock"
POLL_S = 0.1


@dataclass(frozen=True)
class LockState:
    held: bool          # a live process holds the lock now
    pid: int | None     # the pid the file names (the holder's, or a dead trainer's)


def lock_path(run_dir: Path) -> Path:
    return Path(run_dir) / LOCK_FILE


def _recorded_pid(fd: int) -> int | None:
    text = os.pread(fd, 32, 0).decode(errors="replace").strip()
    return int(text) if text.isdigit() else None


def probe(run_dir: Path) -> LockState | None:
    """Who holds ``run_dir``'s lock, or who left it (``None``: there is no lock file)."""
    try:
        fd = os.open(lock_path(run_dir), os.O_RDONLY)
    except (FileNotFoundError, NotADirectoryError):
        return None
    try:
        pid = _recorded_pid(fd)
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return LockState(True, pid)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return LockState(False, pid)
    finally:
        os.close(fd)


def check_not_running(run_dir: Path, action: str, note: Callable[[str], None] | None = None) -> None:
    """Refuse ``action`` (e.g. ``--overwrite``) on a run folder a live trainer holds; report a stale lock.

    ``note`` prints the stale-lock notice (default: nothing is printed).
    """
    state = probe(run_dir)
    if state is None:
        return
    if state.held:
        who = f"process {state.pid}" if state.pid else "another process"
        raise UserError(f"{run_dir} is in use: {who} holds {lock_path(run_dir)} (a trainer of this run is "
                        f"still running); stop that run before {action}; nothing was changed")
    if state.pid is not None and note is not None:
        note(f"{lock_path(run_dir)} was left by process {state.pid}, which is no longer running "
             f"(a trainer that died); taking it over")


def hold(run_dir: Path, timeout_s: float) -> int:
    """Take ``run_dir``'s lock (waiting up to ``timeout_s`` for a dying trainer) and record this pid."""
    path = lock_path(run_dir)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except BlockingIOError:
            if time.monotonic() > deadline:
                pid = _recorded_pid(fd)
                os.close(fd)
                who = f"process {pid}" if pid else "another trainer"
                raise UserError(f"{who} holds {path}: is this run still running?") from None
            time.sleep(POLL_S)
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def release(fd: int) -> None:
    """A clean exit: empty the lock file (so that it names no dead trainer), then let it go."""
    try:
        os.ftruncate(fd, 0)
    finally:
        os.close(fd)


@contextmanager
def holding(run_dir: Path, timeout_s: float) -> Iterator[None]:
    """:func:`hold` ``run_dir``'s lock for the ``with`` block, then :func:`release` it."""
    fd = hold(run_dir, timeout_s)
    try:
        yield
    finally:
        release(fd)
