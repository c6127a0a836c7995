"""Presets that extend others: a variant states only what it changes; bad chains are named."""

from __future__ import annotations

from pathlib import Path

import pytest

import mtasp.config.run as run_config
from mtasp.config.base import ConfigError, to_dict
from mtasp.config.run import load_run_config
from mtasp.run.resume import flatten

REPO = Path(__file__).resolve().parents[2]
# What a grid cell sets beyond its preset: its seed, the grid's evaluation stream, the live intern.
CELL_ONLY = {"seed", "curriculum.eval_seed", "curriculum.train_intern"}


def _fields(config) -> dict:
    return flatten(to_dict(config))


@pytest.mark.parametrize("task", ["block", "racetrack"])
def test_a_vector_preset_is_what_its_grid_ran(task: str):
    """`driving-TASK-vector` is the config of the 5-seed grid without the map, field for field,
    but for what each cell sets itself."""
    preset = _fields(load_run_config(f"driving-{task}-vector"))
    cell_config = REPO / f"docs/results/driving-vector/{task}/cells/N4/seed1/config.yaml"
    cell = _fields(load_run_config(None, cell_config))
    assert preset["network.map_encoder"] == "none"
    assert {key for key in preset if preset[key] != cell[key]} <= CELL_ONLY


def test_a_variant_keeps_its_base_and_changes_only_what_it_states():
    base = _fields(load_run_config("driving-racetrack"))
    variant = _fields(load_run_config("driving-racetrack-vector"))
    changed = {key for key in base if base[key] != variant[key]}
    assert changed == {"network.map_encoder", "curriculum.episodes"}
    assert variant["curriculum.student_steps"] == base["curriculum.student_steps"] == 400


def _presets(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, files: dict[str, str]) -> None:
    for name, text in files.items():
        (tmp_path / f"{name}.yaml").write_text(text)
    monkeypatch.setattr(run_config, "PRESET_DIR", tmp_path)


def test_a_chain_of_presets_folds_section_by_section(tmp_path, monkeypatch):
    _presets(tmp_path, monkeypatch, {
        "a": "task: fetch-reach\ncurriculum: {n_teachers: 2, goals_per_teacher: 3}\n",
        "b": "extends: a\ncurriculum: {n_teachers: 4}\n",
        "c": "extends: b\nseed: 7\n"})
    config = load_run_config("c")
    assert (config.seed, config.curriculum.n_teachers, config.curriculum.goals_per_teacher) == (7, 4, 3)


@pytest.mark.parametrize(("files", "message"), [
    ({"a": "extends: a\n"}, r"^preset 'a': extends: 'a' extends it in turn \(a cycle\)$"),
    ({"a": "extends: b\n", "b": "extends: a\n"}, r"^preset 'b': extends: 'a' extends it in turn"),
    ({"a": "extends: nope\n"}, r"^unknown preset 'nope' \(extended by preset 'a'\)"),
    ({"a": "extends: [b]\n"}, r"^preset 'a': extends: expected a preset name, got \['b'\]$"),
])
def test_a_bad_extends_is_named(tmp_path, monkeypatch, files: dict[str, str], message: str):
    _presets(tmp_path, monkeypatch, files)
    with pytest.raises(ConfigError, match=message):
        load_run_config("a")
