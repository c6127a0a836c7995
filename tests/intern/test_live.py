"""The live intern without a run: its checkpoint survives a crash in mid-swap, its stats never
run ahead of it, its lease is off the loop."""

from __future__ import annotations

import asyncio
import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from mtasp.config.run import load_run_config
from mtasp.intern.live import CHECKPOINT_DIR, InternLearner, InternRun
from mtasp.tasks.base import StartState
from mtasp.trial.rollout import Phase, Rollout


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


def _attempt(spec, episode: int, rng: np.random.Generator) -> SimpleNamespace:
    """A recorder whose trial held one 5-step intern attempt (what ``LiveIntern._learn`` reads)."""
    steps = 5

    def uniform(array_spec, *lead: int) -> np.ndarray:
        return rng.uniform(-1, 1, (*lead, *array_spec.shape)).astype(np.float32)

    goal = uniform(spec.goal)
    phase = Phase(vectors=uniform(spec.observation, steps + 1), achieved_goals=uniform(spec.goal, steps + 1),
                  actions=uniform(spec.action, steps), desired_goal=goal, truncated=True)
    rollout = Rollout(episode=episode, teacher_index=0, start_state=StartState(spec.name, b""), goal=goal,
                      goal_valid=True, intern=phase)
    return SimpleNamespace(finish=lambda: SimpleNamespace(rollout=rollout))


def test_the_stats_never_count_an_update_round_whose_weights_are_not_saved(tmp_path, monkeypatch):
    # Two trials that end together: the one that completes a round of N * m attempts, and the next.
    # The second one's stats must not report the round before the first one has saved it, or an
    # intern killed in between leaves no checkpoint for the next one to resume from.
    import mtasp.intern.live as live

    attached = live.LiveIntern(InternRun(tmp_path, load_run_config("fetch-reach-quick"), "r1", "", ""))
    attached.run.out_dir.mkdir()  # as run_until_done does
    claimed: list[tuple[int, bool]] = []
    write_stats = attached._write_stats

    def checked_write_stats():
        saved = (attached.run.out_dir / CHECKPOINT_DIR / "learner.json").is_file()
        claimed.append((attached.stats.updates, saved))
        write_stats()

    monkeypatch.setattr(attached, "_write_stats", checked_write_stats)
    rng = np.random.default_rng(0)
    per_round = attached.learner.attempts_per_update

    async def main():
        for episode in range(per_round - 1):
            await attached._learn(_attempt(attached.learner.spec, episode, rng))
        await asyncio.gather(*(attached._learn(_attempt(attached.learner.spec, per_round, rng))
                               for _ in range(2)))

    try:
        asyncio.run(asyncio.wait_for(main(), 60))
    finally:
        attached.learner.close()
        attached.metrics.close()
    assert len(claimed) == per_round + 1
    assert max(updates for updates, _ in claimed) >= 1
    assert all(saved for updates, saved in claimed if updates >= 1), claimed
