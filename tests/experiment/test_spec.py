"""Experiment specs: the grid's cells and their configs, and bad specs refused by name."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from mtasp.config.base import ConfigError
from mtasp.errors import UserError
from mtasp.experiment.spec import cells, load_spec

BASE = {"name": "grid", "preset": "fetch-reach", "set": ["buffer.hindsight=none"], "goals_per_episode": 16,
        "seeds": [1, 2], "tuning_seeds": [100],
        "configs": [{"name": "N1", "teachers": 1}, {"name": "N4", "teachers": 4},
                    {"name": "none", "baseline": "no_curriculum"},
                    {"name": "random", "baseline": "random_policy"},
                    {"name": "oracle", "baseline": "oracle"},
                    {"name": "N1-offline", "offline_from": "N1"}]}


def _write(tmp_path: Path, **changes) -> Path:
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump({**BASE, **changes}))
    return path


def test_cells_keep_n_times_m_and_the_seed(tmp_path: Path) -> None:
    grid = cells(load_spec(_write(tmp_path)))
    assert [cell.key for cell in grid][:3] == ["N1/seed1", "N1/seed2", "N4/seed1"]
    by_key = {cell.key: cell for cell in grid}
    n4 = by_key["N4/seed2"].config
    assert (n4.curriculum.n_teachers, n4.curriculum.goals_per_teacher, n4.seed) == (4, 4, 2)
    assert n4.buffer.hindsight == "none"
    assert n4.torch_threads == 1
    none = by_key["none/seed1"].config.curriculum
    assert (none.mode, none.n_teachers * none.goals_per_teacher) == ("none", 16)
    assert by_key["N1-offline/seed2"].config is None
    assert by_key["N1-offline/seed2"].source_key == "N1/seed2"


@pytest.mark.parametrize(("changes", "message"), [
    ({"configs": [{"name": "N3", "teachers": 3}]},
     "configs[0].teachers: 3 does not divide goals_per_episode"),
    ({"configs": [{"name": "a", "teachers": 1}, {"name": "a", "teachers": 2}]},
     "configs[1].name: 'a' appears"),
    ({"configs": [{"name": "x", "offline_from": "N1"}, {"name": "N1", "teachers": 1}]},
     "configs[0].offline_from: 'N1' is not an earlier training config"),
    ({"tuning_seeds": [2]}, "tuning_seeds: [2] are also reported seeds"),
    ({"seeds": []}, "seeds: expected distinct seeds"),
    ({"configs": [{"name": "none", "baseline": "no_curriculum", "teachers": 2}]}, "takes no teachers"),
    ({"configs": [{"name": "N1", "teachers": 1, "set": ["td3.batch_size=many"]}]},
     "configs 'N1': td3.batch_size: expected int"),
])
def test_a_bad_spec_is_refused_naming_the_field(tmp_path: Path, changes: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        cells(load_spec(_write(tmp_path, **changes)))


def test_the_runner_builds_each_cells_command(tmp_path: Path) -> None:
    from mtasp.experiment.runner import Grid, command

    spec = load_spec(_write(tmp_path))
    by_key = {cell.key: cell for cell in cells(spec)}
    grid = Grid(spec, tmp_path / "results", tmp_path / "work")
    fresh = command(grid, by_key["N4/seed1"])
    assert fresh[2:4] == ["mtasp", "local"]
    assert "--overwrite" in fresh
    config_file = Path(fresh[fresh.index("--config") + 1])
    assert yaml.safe_load(config_file.read_text())["curriculum"]["n_teachers"] == 4
    assert command(grid, by_key["random/seed1"])[-2:] == ["--baseline", "random_policy"]
    assert command(grid, by_key["oracle/seed1"])[-2:] == ["--baseline", "oracle"]
    stacked = Grid(spec, grid.results, grid.work, stack=True)
    assert command(stacked, by_key["N4/seed1"])[3] == "train"
    assert command(stacked, by_key["none/seed1"])[3] == "local"      # the stack runs teachers only
    (grid.run_dir(by_key["N4/seed1"]) / "checkpoint").mkdir(parents=True)
    (grid.run_dir(by_key["N4/seed1"]) / "checkpoint" / "manifest.json").write_text("{}")
    assert command(grid, by_key["N4/seed1"])[4:6] == ["--resume", str(grid.run_dir(by_key["N4/seed1"]))]
    neither = r"goals of cell N1/seed1 are neither in .*N1/seed1/goals\.jsonl nor in .*/goals\.jsonl\.gz"
    with pytest.raises(UserError, match=neither):
        command(grid, by_key["N1-offline/seed1"])
    (grid.run_dir(by_key["N1/seed1"])).mkdir(parents=True)
    (grid.run_dir(by_key["N1/seed1"]) / "goals.jsonl").write_text("")
    offline = command(grid, by_key["N1-offline/seed1"])
    assert offline[offline.index("--from-goals") + 1] == str(grid.run_dir(by_key["N1/seed1"]))
    assert "--set=seed=1" in offline


def test_results_of_another_config_are_refused_by_name(tmp_path: Path) -> None:
    from mtasp.config.base import read_file, save_config
    from mtasp.experiment.runner import Grid, check_configs

    spec = load_spec(_write(tmp_path))
    grid = Grid(spec, tmp_path / "results", tmp_path / "work")
    cell = {c.key: c for c in cells(spec)}["N4/seed1"]
    grid.result_dir(cell).mkdir(parents=True)
    save_config(cell.config, grid.result_dir(cell) / "config.yaml")
    check_configs(grid)                                   # the same config: fine
    saved = read_file(grid.result_dir(cell) / "config.yaml")
    del saved["launcher"]["wait_for_intern_s"]            # written before the key existed
    (grid.result_dir(cell) / "config.yaml").write_text(yaml.safe_dump(saved))
    check_configs(grid)                                   # a key added since takes its default: fine
    saved["launcher"]["retired_option"] = 1
    (grid.result_dir(cell) / "config.yaml").write_text(yaml.safe_dump(saved))
    with pytest.raises(UserError, match=r"config.yaml is not a config this version reads \(launcher.retired"):
        check_configs(grid)
    save_config(cell.config, grid.result_dir(cell) / "config.yaml")
    edited = load_spec(_write(tmp_path, set=["buffer.hindsight=future"]))
    with pytest.raises(UserError, match=r"results/N4/seed1/config.yaml is not the config the spec gives"):
        check_configs(Grid(edited, grid.results, grid.work))


def test_only_some_configs_keep_their_place_in_the_whole_spec(tmp_path: Path) -> None:
    from mtasp.experiment.runner import Grid

    spec = load_spec(_write(tmp_path))
    order = {cell.grid.name: cell.order for cell in cells(spec)}
    some = Grid(spec, tmp_path / "results", tmp_path / "work", only=("random", "N1-offline"))
    picked = some.cells()
    # an offline config brings its source; results made this way sort as in a full run
    assert sorted({cell.grid.name for cell in picked}) == ["N1", "N1-offline", "random"]
    assert all(cell.order == order[cell.grid.name] for cell in picked)
    assert len(Grid(spec, some.results, some.work).cells()) == len(cells(spec))


def test_the_runner_completes_whole_seeds_first(tmp_path: Path) -> None:
    """Cells run seed-major, so a grid stopped between sittings holds every config at its first seeds."""
    from mtasp.experiment.runner import run_order

    spec = load_spec(_write(tmp_path, seeds=[3, 1]))
    ordered = sorted(cells(spec), key=lambda cell: run_order(spec, cell))
    assert [cell.key for cell in ordered[:7]] == ["N1/seed3", "N4/seed3", "none/seed3", "random/seed3",
                                                  "oracle/seed3", "N1-offline/seed3", "N1/seed1"]
