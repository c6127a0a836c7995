"""The live intern's checkpoint: a crash while it is swapped in never loses the previous one."""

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
