"""The full stack as separate processes on 127.0.0.1: a short FetchReach run with 2 teachers.

``mtasp train`` starts the orchestrator, the model registry, the environment, the actors
and the trainer, then the launcher; ``mtasp eval`` then scores the saved weights.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers.services import REPO, wait_until

pytest.importorskip("gymnasium_robotics")

EPISODES, TEACHERS, GOALS, EVAL_EPISODES, EVAL_EVERY = 3, 2, 2, 3, 2
QUICK = [
    "--preset", "fetch-reach-quick",
    "--set", f"curriculum.episodes={EPISODES}", "--set", f"curriculum.n_teachers={TEACHERS}",
    "--set", f"curriculum.goals_per_teacher={GOALS}", "--set", f"curriculum.eval_episodes={EVAL_EPISODES}",
    "--set", f"curriculum.eval_every={EVAL_EVERY}", "--set", "curriculum.teacher_steps=8",
    "--set", "curriculum.student_steps=8", "--set", "td3.batch_size=16",
    "--set", "curriculum.student_updates_per_episode=5", "--set", "curriculum.teacher_updates_per_goal=2",
    "--set", "launcher.trials_in_flight=3",
]


def mtasp(*args: str, timeout: float = 240.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mtasp", *args], capture_output=True, text=True, cwd=REPO,
                          timeout=timeout)


def rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


# Both semantics of the embedded orchestrator: with our extensions (the default) and as the
# official one (docs/cogment-protocol-notes.md); the run must not depend on the difference.
SEMANTICS = ["embedded", "official"]


@pytest.fixture(scope="module", params=SEMANTICS)
def finished_run(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    run_dir = tmp_path_factory.mktemp(f"e2e-{request.param}") / "run"
    result = mtasp("train", *QUICK, "--set", f"services.semantics={request.param}", "--run-dir", str(run_dir),
                   "--no-progress")
    logs = "\n".join(f"--- {log.name}\n{log.read_text()[-3000:]}"
                     for log in sorted((run_dir / "logs").glob("*.log")))
    assert result.returncode == 0, f"{result.stderr}\n{logs}"
    return run_dir


@pytest.mark.slow
def test_the_run_folder_has_config_metrics_plot_weights_and_goals(finished_run: Path):
    for name in ("config.yaml", "run.json", "services.json", "metrics.csv", "eval.csv", "plot.png",
                 "goals.jsonl", "trainer_stats.json", "launcher_stats.json", "checkpoint/learner.json"):
        assert (finished_run / name).is_file(), name
    weights = sorted(p.name for p in (finished_run / "checkpoint" / "weights").glob("*.safetensors"))
    assert weights == ["student.safetensors", "teacher-0.safetensors", "teacher-1.safetensors"]
    assert list((finished_run / "tensorboard").glob("events.out.tfevents.*"))
    assert (finished_run / "plot.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    metrics = rows(finished_run / "metrics.csv")
    assert [int(r["episode"]) for r in metrics] == list(range(1, EPISODES + 1))
    assert all(int(r["trials"]) == TEACHERS * GOALS for r in metrics)
    coverage = [float(r["coverage"]) for r in metrics]
    assert coverage == sorted(coverage)
    assert coverage[-1] > 0
    evals = rows(finished_run / "eval.csv")
    assert [int(r["episode"]) for r in evals] == [0, 2, 3]
    assert all(0.0 <= float(r["success_rate"]) <= 1.0 for r in evals)
    # every evaluation row has the budget spent by the episodes it evaluates
    assert [int(r["goals_proposed"]) for r in evals] == [e * TEACHERS * GOALS for e in (0, 2, 3)]
    for r in evals:
        assert int(r["env_steps"]) == int(r["student_env_steps"]) + int(r["teacher_env_steps"])
    assert int(evals[-1]["student_updates"]) > 0
    assert int(evals[0]["teacher_updates"]) == 0

    from mtasp.run.goal_dataset import read_goal_dataset

    goals = read_goal_dataset(finished_run)
    assert len(goals) == EPISODES * TEACHERS * GOALS
    assert sorted({g.teacher for g in goals}) == [0, 1]
    assert {g.episode for g in goals} == set(range(EPISODES))


@pytest.mark.slow
def test_the_trainer_received_every_trial_and_sample_the_launcher_started(finished_run: Path):
    launched = json.loads((finished_run / "launcher_stats.json").read_text())
    trained = json.loads((finished_run / "trainer_stats.json").read_text())
    evaluation_rounds = 3
    assert launched["trials_started"] == launched["trials_ended"] == trained["trials"]
    assert trained["trials"] == EPISODES * TEACHERS * GOALS + evaluation_rounds * EVAL_EPISODES
    assert launched["by_mode"] == {"train": trained["trials_train"], "eval": trained["trials_eval"]}
    assert launched["samples"] == trained["samples"] > trained["env_steps"]
    assert trained["errors"] == []
    assert trained.get("trials_failed", 0) == 0


@pytest.mark.slow
def test_the_run_records_its_start_up_and_stop(finished_run: Path):
    """``timings.json``: the services' readiness in start order, the first trial, the stop's
    tiers with the trainer first (``benchmarks/startup.py`` reads it)."""
    timings = json.loads((finished_run / "timings.json").read_text())
    ready = timings["ready_by_service_s"]
    assert list(ready) == ["model_registry", "orchestrator", "environment", "actors", "datalog"]
    assert min(ready.values()) > 0
    assert list(ready.values()) == sorted(ready.values())
    assert timings["services_ready_s"] == ready["datalog"]
    # The launcher starts beside the services and finds them ready by itself, so its first trial
    # may come before the stack's own (polled) readiness checks are through.
    assert 0 < timings["first_trial_s"] < 120
    assert list(timings["stop_tiers_s"]) == ["datalog", "environment+actors", "model_registry+orchestrator"]
    assert timings["stop_s"] == pytest.approx(sum(timings["stop_tiers_s"].values()), abs=0.01)


@pytest.mark.slow
def test_actors_follow_the_published_weights_and_versions_advance(finished_run: Path):
    trained = json.loads((finished_run / "trainer_stats.json").read_text())
    learner = trained["learner_versions"]
    assert learner["student"] >= 2
    assert learner["teacher/0"] >= 2
    assert learner["teacher/1"] >= 2
    # Each agent's actions came from newer and newer weights: the final evaluation used the
    # student's last version, the teachers' last episode the version before their last update.
    assert trained["action_versions"]["student"] == learner["student"]
    for teacher in ("teacher/0", "teacher/1"):
        assert trained["action_versions"][teacher] == learner[teacher] - 1
    metrics = rows(finished_run / "metrics.csv")
    assert all(int(r["policy_lag_max"]) == 0 for r in metrics)  # episode e+1 waited for e's weights
    actor_log = (finished_run / "logs" / "actors.log").read_text()
    assert actor_log.count("student: loaded registry version") >= 3
    # The actors stop before the registry they follow (Stack.stop's tiers): no lost-connection errors.
    assert "communication lost" not in actor_log, actor_log[-2000:]


@pytest.mark.slow
def test_mtasp_eval_scores_the_saved_weights_like_the_runs_final_evaluation(finished_run: Path, tmp_path):
    out = tmp_path / "eval.json"
    result = mtasp("eval", str(finished_run), "--json", str(out), timeout=120)
    assert result.returncode == 0, result.stderr
    score = json.loads(out.read_text())
    final = rows(finished_run / "eval.csv")[-1]
    # Same weights, same start states and goals, no noise: the in-process score equals the distributed one.
    assert score["success_rate"] == pytest.approx(float(final["success_rate"]))
    assert score["episodes"] == EVAL_EPISODES
    assert "success rate" in result.stdout


@pytest.mark.slow
def test_a_dead_environment_stops_the_run_with_a_clear_error(tmp_path: Path):
    # With no restarts allowed (services.restarts=0); tests/distributed/test_crash_safety.py has the restarts.
    run_dir = tmp_path / "run"
    argv = [sys.executable, "-m", "mtasp", "train", *QUICK, "--set", "curriculum.episodes=200",
            "--set", "launcher.trial_timeout_s=60", "--set", "services.restarts=0",
            "--run-dir", str(run_dir), "--no-progress"]
    process = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_until(lambda: (run_dir / "metrics.csv").exists() or process.poll() is not None, 120,
                   "the first episode")
        assert process.poll() is None, process.communicate()[1]
        environment = json.loads((run_dir / "services.json").read_text())["environment"]["pid"]
        os.kill(environment, signal.SIGKILL)
        started = time.monotonic()
        _, stderr = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 3, stderr
    error = [line for line in stderr.splitlines() if "error:" in line]
    assert error, stderr
    assert "the environment service died" in error[0], stderr
    assert "Traceback" not in stderr, stderr
    assert f"mtasp train --resume {run_dir}" in error[0]
    assert time.monotonic() - started < 90
    assert "stopped" in stderr.splitlines()[-1] or "stopped" in stderr
