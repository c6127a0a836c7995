"""The config machinery: typing, unknown keys, overrides, errors that name the field, recording;
and the proof that every field of MTASPConfig is read somewhere."""

from __future__ import annotations

import dataclasses
import re
from typing import ClassVar

import pytest

from mtasp.config import (
    BufferConfig,
    ConfigError,
    CurriculumConfig,
    MTASPConfig,
    NetworkConfig,
    ReadTracker,
    SimulationConfig,
    TD3Config,
    apply_overrides,
    field_docs,
    from_dict,
    leaf_paths,
    load_config,
    save_config,
    to_dict,
)
from mtasp.config.base import ConfigBase, Range
from mtasp.learning.loop import run_algorithm1
from tests.learning.conftest import tiny_config
from tests.learning.toy import ToyTask

CLASSES = (MTASPConfig, TD3Config, NetworkConfig, BufferConfig, CurriculumConfig, SimulationConfig)


@pytest.mark.parametrize(("overrides", "message"), [
    (["td3.batch_size=abc"], "td3.batch_size: expected int, got 'abc'"),
    (["td3.batch_size=1.5"], "td3.batch_size: expected int, got 1.5"),
    (["td3.bogus=1"], "td3.bogus: unknown key"),
    (["bogus=1"], "bogus: unknown key"),
    (["curriculum.gamma=0.5"], "curriculum.gamma: must be greater than alpha"),
    (["td3.tau=0"], "td3.tau: must be in (0, 1]"),
    (["network.map_encoder=resnet"], "network.map_encoder: expected one of 'pooled', 'cnn', 'none'"),
    (["network.map_encoder=none", "network.map_channels=[8]"],
     "network.map_channels: the \"none\" encoder has no conv layers, got [8]"),
    (["network.hidden_sizes=[64, x]"], "network.hidden_sizes[1]: expected int"),
    (["simulation.static_bodies=rigid"],  # the default task is FetchReach
     "simulation.static_bodies: only driving tasks have static bodies to choose; task 'fetch-reach'"),
    (["task=driving-block", "simulation.static_bodies=soft"],
     "simulation.static_bodies: expected one of 'multibody', 'rigid'"),
    (["curriculum.train_intern=1"], "curriculum.train_intern: expected bool, got 1"),
    (["curriculum.beta=-1"], "curriculum.beta: must be in (0, 1000000], got -1.0"),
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


# --------------------------------------------------------------------------- ranges (issue 15, defect 7)

def _numeric_leaves(cls: type | None = None, prefix: str = "") -> list[tuple[str, type]]:
    """(dotted path, scalar type) of every numeric leaf of RunConfig (tuples: their item type)."""
    import typing

    from mtasp.config.run import RunConfig

    cls = cls or RunConfig
    leaves = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        kind, path = hints[f.name], f"{prefix}{f.name}"
        if dataclasses.is_dataclass(kind):
            leaves += _numeric_leaves(kind, f"{path}.")
            continue
        args = [a for a in typing.get_args(kind) if a not in (type(None), Ellipsis)] or [kind]
        if args[0] in (int, float):
            leaves.append((path, args[0]))
    return leaves


NUMERIC = _numeric_leaves()


def _as_override(path: str, kind: type, text: str) -> str:
    from mtasp.config.run import RunConfig

    default = dict(to_dict(RunConfig()))
    for key in path.split("."):
        default = default[key]
    return f"{path}=[{text}]" if isinstance(default, list) else f"{path}={text}"


def test_the_generic_checks_cover_every_numeric_field() -> None:
    paths = {path for path, _ in NUMERIC}
    assert {"seed", "td3.actor_lr", "curriculum.alpha", "launcher.trial_timeout_s",
            "network.hidden_sizes", "curriculum.beta", "checkpoint.buffer_tail"} <= paths
    assert len(paths) >= 50


@pytest.mark.parametrize("path", [path for path, kind in NUMERIC if kind is float])
@pytest.mark.parametrize("text", [".nan", ".inf", "-.inf"])
def test_every_float_field_refuses_nan_and_infinity_naming_its_key(path: str, text: str) -> None:
    from mtasp.config.run import load_run_config

    with pytest.raises(ConfigError) as error:
        load_run_config(None, None, [_as_override(path, float, text)])
    assert str(error.value).startswith(f"{path}: must be a finite number, got "), error.value


@pytest.mark.parametrize(("path", "kind"), NUMERIC)
@pytest.mark.parametrize("sign", [1, -1])
def test_every_numeric_field_has_a_range_both_ways(path: str, kind: type, sign: int) -> None:
    from mtasp.config.run import load_run_config

    absurd = sign * (10**23 if kind is int else 1e23)
    with pytest.raises(ConfigError) as error:
        load_run_config(None, None, [_as_override(path, kind, str(absurd))])
    assert str(error.value).startswith(path), error.value
    assert "must be in " in str(error.value), error.value
    assert f"got {absurd}" in str(error.value), error.value


def test_the_issue_examples_are_refused_by_name() -> None:
    from mtasp.config.run import load_run_config

    for override, message in [("td3.actor_lr=.nan", "td3.actor_lr: must be a finite number, got nan"),
                              ("seed=100000000000000000000000", "seed: must be in [0, 4294967295], got 1"),
                              ("curriculum.alpha=.nan", "curriculum.alpha: must be a finite number"),
                              ("launcher.trial_timeout_s=.nan", "launcher.trial_timeout_s: must be a finite"),
                              ("device=cuda:x", "device: expected a torch device")]:
        with pytest.raises(ConfigError, match=re.escape(message)):
            load_run_config(None, None, [override])


def test_a_numeric_field_without_a_range_is_a_programming_error() -> None:
    @dataclasses.dataclass(frozen=True)
    class Forgetful(ConfigBase):
        count: int = 1
        ratio: float = 0.5
        RANGES: ClassVar[dict[str, Range]] = {"count": Range(0, 9)}

    with pytest.raises(TypeError, match=r"Forgetful\.ratio: a numeric config field needs a Range"):
        Forgetful()
    assert Range(0, 1, low_open=True).problem(0.0) == "must be in (0, 1], got 0.0"
    assert Range(0, 1).problem(float("nan")) == "must be a finite number, got nan"


def test_floats_in_scientific_notation_without_a_dot_are_floats() -> None:
    # YAML 1.1 (PyYAML) reads 1e-3 as a string; YAML 1.2 and every user read it as a number.
    config = load_config(MTASPConfig, None, ["td3.actor_lr=1e-3", "curriculum.alpha=1.5E0"])
    assert (config.td3.actor_lr, config.curriculum.alpha) == (1e-3, 1.5)
    with pytest.raises(ConfigError, match="seed: expected int, got '1e23'"):
        load_config(MTASPConfig, None, ["seed=1e23"])
