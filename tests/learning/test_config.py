"""The config machinery: typing, unknown keys, overrides, errors that name the field, recording;
and the proof that every field of MTASPConfig is read somewhere."""

from __future__ import annotations

import dataclasses

import pytest

from mtasp.config import (
    BufferConfig,
    ConfigError,
    CurriculumConfig,
    MTASPConfig,
    NetworkConfig,
    ReadTracker,
    TD3Config,
    apply_overrides,
    field_docs,
    from_dict,
    leaf_paths,
    load_config,
    save_config,
    to_dict,
)
from mtasp.learning.loop import run_algorithm1
from tests.learning.conftest import tiny_config
from tests.learning.toy import ToyTask

CLASSES = (MTASPConfig, TD3Config, NetworkConfig, BufferConfig, CurriculumConfig)


@pytest.mark.parametrize(("overrides", "message"), [
    (["td3.batch_size=abc"], "td3.batch_size: expected int, got 'abc'"),
    (["td3.batch_size=1.5"], "td3.batch_size: expected int, got 1.5"),
    (["td3.bogus=1"], "td3.bogus: unknown key"),
    (["bogus=1"], "bogus: unknown key"),
    (["curriculum.gamma=0.5"], "curriculum.gamma: must be greater than alpha"),
    (["td3.tau=0"], "td3.tau: must be in (0, 1]"),
    (["network.map_encoder=resnet"], "network.map_encoder: expected one of 'pooled', 'cnn'"),
    (["network.hidden_sizes=[64, x]"], "network.hidden_sizes[1]: expected int"),
    (["curriculum.train_intern=1"], "curriculum.train_intern: expected bool, got 1"),
    (["curriculum.beta=-1"], "curriculum.beta: must be > 0"),
    (["td3=3"], "td3: expected a mapping"),
    (["td3.batch_size"], "expected KEY=VALUE"),
])
def test_errors_name_the_field(overrides: list[str], message: str) -> None:
    with pytest.raises(ConfigError) as error:
        load_config(MTASPConfig, None, overrides)
    assert message in str(error.value)


def test_overrides_parse_yaml_scalars_and_nest() -> None:
    config = load_config(MTASPConfig, None, [
        "td3.batch_size=128", "td3.discount=0.9", "network.hidden_sizes=[64, 32]",
        "curriculum.beta=null", "curriculum.train_intern=true", "curriculum.bc_mode=teacher_policy"])
    assert config.td3.batch_size == 128
    assert config.td3.discount == 0.9
    assert config.network.hidden_sizes == (64, 32)
    assert config.curriculum.beta is None
    assert config.curriculum.train_intern is True
    assert config.curriculum.bc_mode == "teacher_policy"
    assert isinstance(load_config(MTASPConfig, None, ["td3.tau=1"]).td3.tau, float)  # int -> float


def test_file_then_overrides_and_round_trip(tmp_path) -> None:
    path = tmp_path / "run.yaml"
    path.write_text("seed: 7\ntd3:\n  batch_size: 64\ncurriculum:\n  n_teachers: 4\n")
    config = load_config(MTASPConfig, path, ["td3.batch_size=32"])
    assert (config.seed, config.td3.batch_size, config.curriculum.n_teachers) == (7, 32, 4)
    for suffix in ("yaml", "json"):
        save_config(config, tmp_path / f"saved.{suffix}")
        assert load_config(MTASPConfig, tmp_path / f"saved.{suffix}") == config
    assert from_dict(MTASPConfig, to_dict(config)) == config


def test_configs_are_frozen_and_validated_when_built_in_code() -> None:
    config = MTASPConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.seed = 3  # type: ignore[misc]
    with pytest.raises(ConfigError, match="policy_delay"):
        TD3Config(policy_delay=0)


def test_apply_overrides_does_not_mutate_its_input() -> None:
    data = {"td3": {"batch_size": 1}}
    assert apply_overrides(data, ["td3.batch_size=2"]) == {"td3": {"batch_size": 2}}
    assert data == {"td3": {"batch_size": 1}}


@pytest.mark.parametrize("cls", CLASSES)
def test_every_field_has_a_docstring(cls: type) -> None:
    docs = field_docs(cls)
    assert [f.name for f in dataclasses.fields(cls) if not docs.get(f.name)] == []


def test_every_config_field_is_read() -> None:
    """Run the learner and the loop through a ReadTracker: no field may go unread.

    Two runs cover the branches: a map task with every option on (hindsight "future",
    the intern, demonstrations) and the authors' BC form without a map.
    """
    reads: set[str] = set()
    for task, overrides in (
        (ToyTask(with_map=True), ["buffer.hindsight=future", "curriculum.train_intern=true"]),
        (ToyTask(), ["curriculum.bc_mode=teacher_policy", "curriculum.n_teachers=2"]),
    ):
        tracked = ReadTracker(tiny_config(task.spec.name, *overrides))
        run_algorithm1(tracked, task=task)  # type: ignore[arg-type]
        reads |= tracked.reads
    assert sorted(set(leaf_paths(MTASPConfig)) - reads) == []
