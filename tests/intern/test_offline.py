"""The offline intern's schedule (mtasp.intern.offline): recorded episodes, in order, valid goals only."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from mtasp.config.base import to_dict
from mtasp.config.run import load_run_config
from mtasp.errors import UserError
from mtasp.intern.offline import offline_run_config, recorded_episodes
from mtasp.run.goal_dataset import GoalDatasetWriter, GoalRecord

pytest.importorskip("gymnasium_robotics")


def _write_dataset(run_dir: Path, episodes: int, per_episode: int, overrides: list[str],
                   task_name: str = "fetch-reach", invalid_every: int = 0) -> Path:
    """A run folder holding a config and a goal dataset of random valid goals from real s0."""
    from mtasp.tasks.catalog import make_task

    run_dir.mkdir(parents=True, exist_ok=True)
    config = load_run_config("fetch-reach-quick", None, overrides)
    (run_dir / "config.yaml").write_text(yaml.safe_dump(to_dict(config), sort_keys=False))
    task, rng = make_task(task_name), np.random.default_rng(1)
    with GoalDatasetWriter(run_dir / "goals.jsonl") as writer:
        for episode in range(episodes):
            for i in range(per_episode):
                s0 = task.reset(int(rng.integers(2**31)))
                valid = not (invalid_every and i % invalid_every == 0)
                writer.append([GoalRecord(episode=episode, teacher=i % 2, trial=f"src-e{episode:05d}-{i:04d}",
                                          start_state=s0, goal=task.sample_random_goal(rng), valid=valid)])
    task.close()
    return run_dir


def test_recorded_episodes_keep_the_recorded_order_and_skip_invalid_goals(tmp_path: Path):
    from mtasp.run.goal_dataset import read_goal_dataset

    source = _write_dataset(tmp_path / "src", episodes=3, per_episode=3, overrides=[], invalid_every=3)
    episodes = recorded_episodes(read_goal_dataset(source))
    assert [[r.trial for r in goals] for goals in episodes] == [
        [f"src-e{e:05d}-{i:04d}" for i in (1, 2)] for e in range(3)]


def test_an_offline_run_trains_on_every_recorded_episode_or_on_the_first_k_asked_for(tmp_path: Path):
    source = _write_dataset(tmp_path / "src", episodes=3, per_episode=2, overrides=["curriculum.episodes=7"])
    # the source's own curriculum.episodes (7) is what it was configured for, not a request
    assert offline_run_config(source, None, None, []).curriculum.episodes == 3
    assert offline_run_config(source, None, None, ["curriculum.episodes=2"]).curriculum.episodes == 2
    assert offline_run_config(source, "fetch-reach-quick", None,
                              ["curriculum.episodes=1"]).curriculum.episodes == 1
    with pytest.raises(UserError, match=r"curriculum.episodes: 4 asked for, .* holds 3 episodes"):
        offline_run_config(source, None, None, ["curriculum.episodes=4"])
