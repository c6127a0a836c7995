"""The live intern's lease (mtasp.intern.lease): fresh until its TTL, for its run only."""

from __future__ import annotations

from pathlib import Path

from mtasp.intern import lease


def test_the_lease_is_fresh_until_its_ttl_and_only_for_its_run(tmp_path: Path):
    assert not lease.intern_attached(tmp_path, "run-a")
    held = lease.write_lease(tmp_path, "run-a", ttl_s=30.0)
    assert lease.intern_attached(tmp_path, "run-a")
    assert not lease.intern_attached(tmp_path, "run-b")
    assert not held.fresh(now=held.refreshed + 30.0)
    assert held.fresh(now=held.refreshed + 29.0)
    lease.release_lease(tmp_path)
    assert not lease.lease_path(tmp_path).exists()
