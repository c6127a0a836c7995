"""Shared fixtures: tiny configs and toy tasks, so unit tests run in seconds."""

from __future__ import annotations

import pytest
import torch

from mtasp.config import MTASPConfig, load_config

# The machine's cores are shared; one intra-op thread keeps tests fast and repeatable.
torch.set_num_threads(1)

TINY = [
    "td3.batch_size=16", "network.hidden_sizes=[32,32]", "network.map_channels=[4,8]",
    "network.map_features=16", "network.map_pool=3", "buffer.capacity=5000", "buffer.demo_capacity=5000",
    "buffer.hindsight=none",
    "curriculum.teacher_steps=8", "curriculum.student_steps=8", "curriculum.demo_batch_size=8",
    "curriculum.student_updates_per_episode=4", "curriculum.teacher_updates_per_goal=2",
    "curriculum.episodes=2", "curriculum.eval_every=1", "curriculum.eval_episodes=2",
]


def tiny_config(task: str = "toy-point", *overrides: str) -> MTASPConfig:
    return load_config(MTASPConfig, None, [f"task={task}", *TINY, *overrides])


@pytest.fixture
def tiny() -> MTASPConfig:
    return tiny_config()
