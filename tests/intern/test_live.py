"""The live intern without a run: its checkpoint survives a crash in mid-swap, its lease is off the loop."""

from __future__ import annotations

import asyncio
import os
from pathlib import Path

import pytest

from mtasp.config.run import load_run_config
from mtasp.intern.live import CHECKPOINT_DIR, InternLearner, InternRun


def intern(run_dir: Path) -> InternLearner:
    return InternLearner(InternRun(run_dir, load_run_config("fetch-reach-quick"), "r1", "", ""))


def test_a_crash_while_the_new_checkpoint_is_swapped_in_keeps_the_previous_one(tmp_path, monkeypatch):
    directory = tmp_path / CHECKPOINT_DIR
    first = intern(tmp_path)
    first.learner.agents["intern"].version = 7
    asyncio.run(first.save(directory))
    first.learner.agents["intern"].version = 8

    real_replace, real_rename = os.replace, Path.rename

    def crash_on_swap_in(source, target):
        if Path(source).name.endswith(".tmp"):  # the new checkpoint, moving into place
            raise OSError("killed")
        return real_replace(source, target)

    monkeypatch.setattr(os, "replace", crash_on_swap_in)
    monkeypatch.setattr(Path, "rename", lambda self, target: crash_on_swap_in(self, target) or Path(target))
    with pytest.raises(OSError, match="killed"):
        asyncio.run(first.save(directory))
    first.close()
    monkeypatch.setattr(os, "replace", real_replace)
    monkeypatch.setattr(Path, "rename", real_rename)

    later = intern(tmp_path)  # the next intern attached to this run
    assert later.resume(directory)
    assert later.learner.agents["intern"].version == 7
    later.close()


def test_the_lease_is_written_and_released_off_the_event_loop(tmp_path, monkeypatch):
    import threading

    import mtasp.intern.live as live

    writers: list[threading.Thread] = []
    monkeypatch.setattr(live, "write_lease", lambda *args: writers.append(threading.current_thread()))
    monkeypatch.setattr(live, "release_lease", lambda *args: writers.append(threading.current_thread()))

    async def main():
        attached = live.LiveIntern(InternRun(tmp_path, load_run_config("fetch-reach-quick"), "r1", "", ""))
        watch = asyncio.get_running_loop().create_future()
        asyncio.get_running_loop().call_later(0.05, watch.set_result, None)  # the run's orchestrator goes
        try:
            await attached.hold_lease(watch)
        finally:
            attached.learner.close()
            attached.metrics.close()

    asyncio.run(asyncio.wait_for(main(), 10))
    assert len(writers) == 2
    assert threading.main_thread() not in writers
