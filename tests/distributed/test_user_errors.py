"""Bad input gives one clear line (no traceback), and nothing hangs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from mtasp.config.base import to_dict
from mtasp.config.run import load_run_config
from tests.helpers.cli import assert_one_line_error, cli
from tests.helpers.services import REPO, free_port


def run(*argv: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *argv], capture_output=True, text=True, cwd=REPO, timeout=timeout)


@pytest.mark.parametrize(("args", "fragments"), [
    (["--preset", "fetch-reach-slow"], ["unknown preset 'fetch-reach-slow'", "fetch-reach-quick"]),
    (["--preset", "fetch-reach-quick", "--set", "task=fetch-teleport"],
     ["task: unknown task 'fetch-teleport'"]),
    (["--preset", "fetch-reach-quick", "--set", "curriculum.episodes=many"],
     ["curriculum.episodes: expected int, got 'many'"]),
    (["--set", "launcher.trials_in_flight=0"], ["launcher.trials_in_flight: must be in [1, 1024], got 0"]),
    (["--set", "services.orchestrator=localhost:9000"], ["services.orchestrator: expected an endpoint"]),
    (["--set", "curriculum.mode=none"], ["curriculum.mode"]),
])
def test_bad_configs_are_named_in_one_line(tmp_path: Path, capsys, args, fragments):
    result = cli(capsys, "train", *args, "--run-dir", str(tmp_path / "run"))
    assert_one_line_error(result, *fragments)
    assert not (tmp_path / "run").exists()  # nothing started, nothing written


def test_an_existing_run_folder_is_not_overwritten_silently(tmp_path: Path, capsys):
    (tmp_path / "metrics.csv").write_text("precious\n")
    result = cli(capsys, "train", "--preset", "fetch-reach-quick", "--run-dir", str(tmp_path))
    assert_one_line_error(result, "exists and is not empty", "--overwrite")
    assert (tmp_path / "metrics.csv").read_text() == "precious\n"


def test_an_unreachable_orchestrator_is_named(tmp_path: Path):
    config = load_run_config("fetch-reach-quick", None, ["launcher.connect_timeout_s=1"])
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(to_dict(config)))
    urls = [f"grpc://127.0.0.1:{free_port()}" for _ in range(5)]
    flags = ["--orchestrator", "--model-registry", "--environment", "--actors", "--datalog"]
    argv = [arg for flag, url in zip(flags, urls, strict=True) for arg in (flag, url)]
    result = run("-m", "mtasp.app.orchestrator", "--run-dir", str(tmp_path), "--run-id", "r1",
                 "--no-progress", *argv)
    assert_one_line_error(result, f"cannot reach the orchestrator at {urls[0]}")


def test_an_unreachable_model_registry_is_named(tmp_path: Path):
    config = load_run_config("fetch-reach-quick")
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(to_dict(config)))
    url = f"grpc://127.0.0.1:{free_port()}"
    result = run("-m", "mtasp.app.trainer", "--run-dir", str(tmp_path), "--run-id", "r1",
                 "--port", str(free_port()),
                 "--model-registry", url, "--connect-timeout", "1")
    assert_one_line_error(result, f"cannot reach the model registry at {url}")


def test_eval_and_plot_of_a_folder_that_is_not_a_run(tmp_path: Path, capsys):
    assert_one_line_error(cli(capsys, "eval", str(tmp_path)), "not a run folder")
    assert_one_line_error(cli(capsys, "plot", str(tmp_path)), "no eval.csv or metrics.csv")


def test_services_not_ready_in_time_stop_the_run_naming_one_and_the_launcher_with_them(tmp_path: Path):
    """The launcher starts while the services start; when one does not get ready within
    ``services.startup_timeout_s``, the run ends with that service's error, not the launcher's."""
    run_dir = tmp_path / "run"
    result = run("-m", "mtasp", "train", "--preset", "fetch-reach-quick", "--run-dir", str(run_dir),
                 "--no-progress", "--set", "services.startup_timeout_s=0.05")
    assert result.returncode == 2, result.stderr
    assert "did not accept connections" in result.stderr, result.stderr
    assert "within 0 s" in result.stderr
    assert "launcher: error" not in result.stderr
    assert "Traceback" not in result.stderr
    assert not (run_dir / "launcher_stats.json").exists()  # stopped before it ran a trial
