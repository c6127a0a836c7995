"""Config discovery: `mtasp config show|validate`, presets in `--help`, `--seed`, the default run folder."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest
import yaml

from mtasp.cli import build_parser, main
from mtasp.commands.train import default_run_dir_for
from mtasp.config.base import from_dict, leaf_paths
from mtasp.config.describe import all_field_docs, describe
from mtasp.config.run import RunConfig, load_run_config, preset_names


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_config_show_prints_every_field_with_value_type_and_docstring(capsys):
    code, out, _ = run_cli(capsys, "config", "show", "--preset", "fetch-reach-quick")
    assert code == 0
    config = load_run_config("fetch-reach-quick")
    infos = {info.path: info for info in describe(config)}
    assert set(leaf_paths(RunConfig)) <= set(infos)
    for path in leaf_paths(RunConfig):
        assert infos[path].doc, f"{path} has no docstring"
        assert infos[path].type
    # the output is a config file: the same config comes back from it
    assert from_dict(RunConfig, yaml.safe_load(out)) == config
    assert "# int: N, the number of teachers.\n  n_teachers: 2\n" in out
    assert "# one of 'none', 'final', 'future':" in out  # a Literal's choices


def test_docstrings_of_inherited_fields_are_found():
    docs = all_field_docs(RunConfig)
    assert "seed" in docs
    assert "tracking" in docs
    assert "launcher" in docs


def test_config_show_applies_overrides_and_seed(capsys):
    code, out, _ = run_cli(capsys, "config", "show", "--set", "curriculum.n_teachers=3", "--seed", "7")
    assert code == 0
    data = yaml.safe_load(out)
    assert data["curriculum"]["n_teachers"] == 3
    assert data["seed"] == 7
    assert out.startswith("# mtasp run config: defaults + --set curriculum.n_teachers=3")


def test_config_validate_accepts_a_good_file_and_names_the_bad_key(tmp_path, capsys):
    good = tmp_path / "good.yaml"
    good.write_text("task: fetch-reach\ncurriculum:\n  n_teachers: 4\n")
    code, out, _ = run_cli(capsys, "config", "validate", str(good))
    assert code == 0
    assert "valid (task fetch-reach, 4 teacher(s)" in out
    bad = tmp_path / "bad.yaml"
    bad.write_text("curriculum:\n  n_teacher: 4\n")
    code, _, err = run_cli(capsys, "config", "validate", str(bad))
    assert code == 2
    assert err.strip() == ("mtasp config: error: curriculum.n_teacher: unknown key; "
                           "did you mean 'curriculum.n_teachers'?")


@pytest.mark.parametrize(("override", "message"), [
    ("curiculum.episodes=3", "curiculum: unknown key; did you mean 'curriculum'?"),
    ("td3.batchsize=3", "td3.batchsize: unknown key; did you mean 'td3.batch_size'?"),
    ("zzz=1", "zzz: unknown key; known keys: task, seed,"),
])
def test_an_unknown_key_suggests_the_closest_one(capsys, override, message):
    code, _, err = run_cli(capsys, "config", "show", "--set", override)
    assert code == 2
    assert message in err
    assert len(err.strip().splitlines()) == 1


def test_an_unknown_preset_suggests_the_closest_one(capsys):
    code, _, err = run_cli(capsys, "config", "show", "--preset", "fetch-reach-quik")
    assert code == 2
    assert "did you mean 'fetch-reach-quick'?" in err


def test_train_help_lists_every_preset_with_what_it_is_for(capsys):
    with pytest.raises(SystemExit):
        build_parser(["train", "--help"]).parse_args(["train", "--help"])
    out = capsys.readouterr().out
    for name in preset_names():
        assert re.search(rf"^  {re.escape(name)} +\S", out, re.M), name
    assert "--seed" in out
    assert "--track" in out
    assert "mtasp config show" in out


def test_the_run_folder_defaults_to_preset_seed_and_time():
    args = argparse.Namespace(preset="fetch-reach-quick", config=None)
    path = default_run_dir_for(args, load_run_config("fetch-reach-quick", overrides=["seed=4"]))
    assert re.fullmatch(r"runs/fetch-reach-quick-s4-\d{8}-\d{6}", str(path)), path
    args = argparse.Namespace(preset=None, config="exp/my-grid.yaml")
    assert Path(default_run_dir_for(args, load_run_config())).name.startswith("my-grid-s0-")


def test_seed_flag_is_applied_last(capsys):
    args = build_parser(["train"]).parse_args(["train", "--preset", "fetch-reach-quick", "--set", "seed=1",
                                                "--seed", "9"])
    from mtasp.commands.common import config_from_args

    assert config_from_args(args).seed == 9


def test_train_with_an_unknown_tracker_is_one_line_and_writes_nothing(tmp_path, capsys):
    code, _, err = run_cli(capsys, "train", "--preset", "fetch-reach-quick", "--track", "wandbb",
                           "--run-dir", str(tmp_path / "run"))
    assert code == 2
    assert err.strip() == ("mtasp train: error: unknown tracker 'wandbb'; did you mean 'wandb'? "
                           "trackers: wandb, mlflow")
    assert not (tmp_path / "run").exists()


def test_train_with_a_tracker_whose_extra_is_missing_names_the_extra(tmp_path, capsys, monkeypatch):
    from mtasp.run import tracking

    real = tracking.importlib.util.find_spec
    monkeypatch.setattr(tracking.importlib.util, "find_spec", lambda name, *a: None if name == "mlflow"
                        else real(name, *a))
    for args in (["--track", "mlflow"], ["--set", "tracking.backend=mlflow"]):
        code, _, err = run_cli(capsys, "train", "--preset", "fetch-reach-quick", *args,
                               "--run-dir", str(tmp_path / "run"))
        assert code == 2
        assert "pip install 'mtasp[mlflow]'" in err
        assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()
