"""Keys renamed so that each word means one thing: an old config names the new key."""

from __future__ import annotations

import pytest
import yaml

from mtasp.config.base import ConfigError
from mtasp.config.run import load_run_config

RENAMED = [("replay", "offline"), ("checkpoint.replay_last", "checkpoint.buffer_tail")]


@pytest.mark.parametrize(("old", "new"), RENAMED)
def test_a_config_file_with_an_old_key_names_the_new_one(tmp_path, old: str, new: str):
    section, _, key = old.rpartition(".")
    leaf = {key: {"goals": "x/goals.jsonl"}} if old == "replay" else {key: 10}
    path = tmp_path / "old.yaml"
    path.write_text(yaml.safe_dump({section: leaf} if section else leaf))
    with pytest.raises(ConfigError, match=rf"^{old}: this key was renamed {new}; use that name$"):
        load_run_config(path=path)


def test_a_set_override_with_an_old_key_names_the_new_one():
    with pytest.raises(ConfigError, match=r"^replay: this key was renamed offline"):
        load_run_config(overrides=["replay.goals=x/goals.jsonl"])


def test_the_new_keys_are_read():
    config = load_run_config(overrides=["offline.goals=x/goals.jsonl", "checkpoint.buffer_tail=10"])
    assert config.offline.goals == "x/goals.jsonl"
    assert config.checkpoint.buffer_tail == 10


def test_an_unknown_key_is_still_unknown():
    with pytest.raises(ConfigError, match=r"^checkpoint.replay_first: unknown key; known keys: "):
        load_run_config(overrides=["checkpoint.replay_first=1"])
