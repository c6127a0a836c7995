"""The live intern's lease: ``RUN_DIR/intern/lease.json``, refreshed while the intern is attached.

The launcher gives training trials the optional intern slot only while a lease is fresh
(refreshed less than ``ttl_s`` ago), so trials do not wait for an intern that is not there.
A detached intern removes its lease (Ctrl-C) or lets it expire (kill -9): at most ``ttl_s``
of trials then wait ``launcher.intern_join_timeout_s`` each for it (docs/interns.md).
"""

from __future__ import annotations

import json
import os
import socket
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from mtasp.atomic import atomic_write

INTERN_DIR = "intern"
LEASE_FILE = "lease.json"
REFRESH_S = 1.0
TTL_S = 4.0


def lease_path(run_dir: str | Path) -> Path:
    return Path(run_dir) / INTERN_DIR / LEASE_FILE


@dataclass(frozen=True)
class Lease:
    """Who holds the lease, and until when it counts (``refreshed + ttl_s``, wall-clock seconds)."""

    run_id: str
    pid: int
    host: str
    refreshed: float
    ttl_s: float = TTL_S

    def fresh(self, now: float | None = None) -> bool:
        return (time.time() if now is None else now) < self.refreshed + self.ttl_s


def write_lease(run_dir: str | Path, run_id: str, ttl_s: float = TTL_S) -> Lease:
    """Take or refresh the lease of this process."""
    lease = Lease(run_id=run_id, pid=os.getpid(), host=socket.gethostname(), refreshed=time.time(),
                  ttl_s=ttl_s)
    path = lease_path(run_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, (json.dumps(asdict(lease)) + "\n").encode(), durable=False)
    return lease


def read_lease(run_dir: str | Path) -> Lease | None:
    """The lease in ``run_dir`` (``None`` if there is none or it cannot be read)."""
    try:
        data = json.loads(lease_path(run_dir).read_text())
        return Lease(run_id=str(data["run_id"]), pid=int(data["pid"]), host=str(data["host"]),
                     refreshed=float(data["refreshed"]), ttl_s=float(data["ttl_s"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None


def intern_attached(run_dir: str | Path, run_id: str) -> bool:
    """Whether a live intern of run ``run_id`` holds a fresh lease in ``run_dir``."""
    lease = read_lease(run_dir)
    return lease is not None and lease.run_id == run_id and lease.fresh()


def release_lease(run_dir: str | Path) -> None:
    """Remove this process's lease (a lease another intern took since is left alone)."""
    lease = read_lease(run_dir)
    if lease is not None and lease.pid == os.getpid() and lease.host == socket.gethostname():
        lease_path(run_dir).unlink(missing_ok=True)
