"""Tiny real ``mtasp train`` runs with ``--track mlflow`` and ``--track wandb`` (offline).

Each test reads back, from the tracker's own store, the metrics the trainer sent, and from the
run's TensorBoard event file the goal pictures (TensorBoard's own event reader).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from mtasp.run.figures import FIGURE_NAMES
from mtasp.run.metrics import read_table
from tests.helpers.services import REPO
from tests.helpers.trackers import mlflow_metric, the_wandb_run_file, wandb_history

pytest.importorskip("gymnasium_robotics")

EPISODES = 2
TINY = ["--preset", "fetch-reach-quick", "--seed", "5",
        "--set", f"curriculum.episodes={EPISODES}", "--set", "curriculum.n_teachers=2",
        "--set", "curriculum.goals_per_teacher=2", "--set", "curriculum.eval_episodes=3",
        "--set", "curriculum.eval_every=1", "--set", "curriculum.teacher_steps=6",
        "--set", "curriculum.student_steps=6", "--set", "td3.batch_size=16",
        "--set", "curriculum.student_updates_per_episode=3", "--set", "curriculum.teacher_updates_per_goal=1",
        "--set", "launcher.trials_in_flight=3", "--no-progress"]


def train(run_dir: Path, *args: str, home: Path) -> None:
    env = {**os.environ, "HOME": str(home)}  # no W&B login: offline
    for name in ("WANDB_API_KEY", "WANDB_MODE", "MLFLOW_TRACKING_URI"):
        env.pop(name, None)
    result = subprocess.run([sys.executable, "-m", "mtasp", "train", *TINY, "--run-dir", str(run_dir), *args],
                            capture_output=True, text=True, cwd=REPO, env=env, timeout=300)
    logs = "\n".join(f"--- {log.name}\n{log.read_text()[-2000:]}" for log in (run_dir / "logs").glob("*.log"))
    assert result.returncode == 0, f"{result.stderr}\n{logs}"


def assert_figures_in_tensorboard(run_dir: Path) -> None:
    events = EventAccumulator(str(run_dir / "tensorboard"), size_guidance={"images": 0})
    events.Reload()
    assert sorted(events.Tags()["images"]) == sorted(f"figures/{name}" for name in FIGURE_NAMES)
    for name in FIGURE_NAMES:
        steps = [image.step for image in events.Images(f"figures/{name}")]
        assert steps == list(range(EPISODES + 1)), (name, steps)  # every evaluation round (figures.every=1)
        assert (run_dir / "figures" / f"{name}-{EPISODES:05d}.png").is_file()


@pytest.mark.slow
def test_track_mlflow_sends_metrics_config_and_plots_to_the_local_store(tmp_path):
    run_dir = tmp_path / "runs" / "tracked"
    train(run_dir, "--track", "mlflow", home=tmp_path)
    uri = f"sqlite:///{tmp_path / 'runs' / 'mlflow.db'}"
    expected = [(int(r["episode"]), float(r["coverage"])) for r in read_table(run_dir, "metrics")]
    run, coverage = mlflow_metric(uri, "mtasp", "metrics/coverage")
    assert coverage == expected
    assert len(coverage) == EPISODES
    success = mlflow_metric(uri, "mtasp", "eval/success_rate")[1]
    assert [step for step, _ in success] == list(range(EPISODES + 1))
    assert run.data.params["seed"] == "5"
    assert run.data.params["tracking.backend"] == "mlflow"
    from mlflow.tracking import MlflowClient

    artifacts = {a.path for a in MlflowClient(tracking_uri=uri).list_artifacts(run.info.run_id, "figures")}
    assert "figures/plot.png" in artifacts
    assert f"figures/coverage-{EPISODES:05d}.png" in artifacts
    assert_figures_in_tensorboard(run_dir)


@pytest.mark.slow
def test_track_wandb_runs_offline_and_its_run_file_holds_the_metrics(tmp_path):
    run_dir = tmp_path / "run"
    train(run_dir, "--track", "wandb", home=tmp_path)
    rows = wandb_history(the_wandb_run_file(run_dir))
    expected = [(int(r["episode"]), float(r["coverage"])) for r in read_table(run_dir, "metrics")]
    logged = [(row["episode"], row["metrics/coverage"]) for row in rows if "metrics/coverage" in row]
    assert logged == expected
    assert len(logged) == EPISODES
    assert sorted(row["episode"] for row in rows if "eval/success_rate" in row) == list(range(EPISODES + 1))
    assert any(row.get("figures/plot/_type") == "image-file" for row in rows)
    assert_figures_in_tensorboard(run_dir)
