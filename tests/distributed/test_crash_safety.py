"""Crash safety end to end: ``kill -9`` of services and of ``mtasp train`` itself, on tiny FetchReach runs.

* the trainer killed in mid-run stops the run (exit 3, pointing at ``--resume``); ``mtasp
  train`` killed in mid-run leaves no service behind; each time ``--resume`` continues, and
  the finished run has every goal, model version, metrics row and evaluation row exactly once;
* the actor service killed in mid-run is restarted by ``mtasp train``, the trials it took
  down are reported and retried, and the run completes by itself.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from tests.distributed.test_end_to_end import QUICK, rows
from tests.helpers.services import REPO, wait_until

pytest.importorskip("gymnasium_robotics")

EPISODES, TEACHERS, GOALS, EVAL_EVERY = 6, 2, 2, 2
RUN = [*QUICK, "--set", f"curriculum.episodes={EPISODES}", "--set", f"curriculum.eval_every={EVAL_EVERY}",
       "--set", "launcher.retry_backoff_s=0.5", "--no-progress"]


def start(*args: str, as_background_job: bool = False) -> subprocess.Popen:
    """``mtasp train ARGS``; ``as_background_job``: as ``mtasp train ... &`` in a script starts it,
    with SIGINT and SIGQUIT ignored (which its children inherit)."""
    return subprocess.Popen([sys.executable, "-m", "mtasp", "train", *args], cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            preexec_fn=_ignore_sigint if as_background_job else None)


def _ignore_sigint() -> None:
    for sig in (signal.SIGINT, signal.SIGQUIT):
        signal.signal(sig, signal.SIG_IGN)


def metrics_rows(run_dir: Path) -> int:
    return len(rows(run_dir / "metrics.csv")) if (run_dir / "metrics.csv").exists() else 0


def wait_for_episodes(process: subprocess.Popen, run_dir: Path, count: int) -> None:
    wait_until(lambda: metrics_rows(run_dir) >= count or process.poll() is not None, 120,
               f"{count} episodes in {run_dir}/metrics.csv")
    assert process.poll() is None, process.communicate()


def service_pid(run_dir: Path, name: str) -> int:
    return json.loads((run_dir / "services.json").read_text())[name]["pid"]


def gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    # A zombie (not reaped yet) is gone too: it holds no files.
    with open(f"/proc/{pid}/stat") as stat:
        return stat.read().split(")")[-1].split()[0] == "Z"


def finish(process: subprocess.Popen, timeout: float = 180) -> tuple[int, str]:
    try:
        _, stderr = process.communicate(timeout=timeout)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    return process.returncode, stderr


def archived_episodes(run_dir: Path, model: str) -> list[int]:
    """The ``episode`` of each archived version of ``model``, in version order."""
    versions = sorted((run_dir / "registry" / model).glob("v*.json"))
    return [int(json.loads(path.read_text())["user_data"]["episode"]) for path in versions]


SEMANTICS = ["embedded", "official"]  # with our orchestrator extensions, and as the official one


@pytest.mark.slow
@pytest.mark.parametrize("semantics", SEMANTICS)
def test_kill_9_of_the_trainer_and_of_mtasp_train_then_resume_loses_and_duplicates_nothing(tmp_path: Path,
                                                                                          semantics: str):
    run_dir = tmp_path / "run"
    # 1. The trainer dies in mid-run: the run stops, saying how to continue.
    process = start(*RUN, "--set", f"services.semantics={semantics}", "--run-dir", str(run_dir))
    wait_for_episodes(process, run_dir, 2)
    os.kill(service_pid(run_dir, "datalog"), signal.SIGKILL)
    code, stderr = finish(process, 120)
    assert code == 3, stderr
    assert f"mtasp train --resume {run_dir}" in stderr, stderr
    assert "Traceback" not in stderr, stderr

    # 2. Resumed, then mtasp train itself dies in mid-run: its services die with it.
    process = start("--resume", str(run_dir), "--no-progress")
    wait_for_episodes(process, run_dir, 4)
    trainer = service_pid(run_dir, "datalog")
    process.kill()
    process.communicate()
    wait_until(lambda: gone(trainer), 30, "the orphaned trainer to die with mtasp train")

    # 3. Resumed again: the run finishes.
    code, stderr = finish(start("--resume", str(run_dir), "--no-progress"))
    assert code == 0, stderr + "\n".join((run_dir / "logs" / "datalog.log").read_text().splitlines()[-30:])
    assert len(json.loads((run_dir / "run.json").read_text())["resumed"]) == 2

    from mtasp.run.goal_dataset import read_goal_dataset

    goals = read_goal_dataset(run_dir)
    per_turn = Counter((g.episode, g.teacher) for g in goals)
    # No gap and no duplicate:
    assert per_turn == {(e, k): GOALS for e in range(EPISODES) for k in range(TEACHERS)}
    assert len({g.trial for g in goals}) == len(goals)
    assert [g.episode for g in goals] == sorted(g.episode for g in goals)
    assert [int(r["episode"]) for r in rows(run_dir / "metrics.csv")] == list(range(1, EPISODES + 1))
    assert [int(r["episode"]) for r in rows(run_dir / "eval.csv")] == list(range(0, EPISODES + 1, EVAL_EVERY))
    run_id = json.loads((run_dir / "run.json").read_text())["run_id"]
    for agent in ("student", "teacher-0", "teacher-1"):
        # One archived version per episode's weights, numbered in episode order: none lost, none twice.
        assert archived_episodes(run_dir, f"{run_id}.{agent}") == list(range(EPISODES + 1)), agent
    trained = json.loads((run_dir / "trainer_stats.json").read_text())
    assert trained["learner_versions"]["student"] == EPISODES
    assert trained["errors"] == []
    assert trained["checkpoint"]["episode"] == EPISODES
    assert trained["checkpoint"]["exact_replay"]


@pytest.mark.slow
@pytest.mark.parametrize("semantics", SEMANTICS)
def test_kill_9_of_the_actor_service_is_restarted_and_its_lost_trials_retried(tmp_path: Path, semantics: str):
    run_dir = tmp_path / "run"
    process = start(*RUN, "--set", f"services.semantics={semantics}", "--run-dir", str(run_dir))
    wait_for_episodes(process, run_dir, 1)
    actors = service_pid(run_dir, "actors")
    os.kill(actors, signal.SIGKILL)
    code, stderr = finish(process)
    assert code == 0, stderr
    assert "the actors service died (status -9); restarting it" in stderr, stderr
    assert service_pid(run_dir, "actors") != actors
    launched = json.loads((run_dir / "launcher_stats.json").read_text())
    trained = json.loads((run_dir / "trainer_stats.json").read_text())
    assert launched["trials_lost"] >= 1, launched
    assert launched["retries"] == launched["trials_lost"], launched
    assert trained["trials_lost"] == launched["trials_lost"]
    documented = ("Required actors", "Failed to initialize all actors")
    assert all(any(reason in lost["reason"] for reason in documented) for lost in launched["lost"]), launched
    assert "lost:" in stderr
    assert "retrying as" in stderr
    # The run is whole: every episode once, every goal once.
    assert [int(r["episode"]) for r in rows(run_dir / "metrics.csv")] == list(range(1, EPISODES + 1))
    assert all(int(r["trials"]) == TEACHERS * GOALS for r in rows(run_dir / "metrics.csv"))
    from mtasp.run.goal_dataset import read_goal_dataset

    goals = read_goal_dataset(run_dir)
    assert Counter((g.episode, g.teacher) for g in goals) == {(e, k): GOALS for e in range(EPISODES)
                                                              for k in range(TEACHERS)}


@pytest.mark.slow
@pytest.mark.parametrize("semantics", SEMANTICS)
def test_kill_9_of_the_environment_service_hangs_no_trial_in_either_semantics(tmp_path: Path, semantics: str):
    """Embedded: the lost environment hard-ends its trials. Official: the orchestrator leaves them
    to max_inactivity (ended at its next garbage collection, or by the launcher's InactivityWatch,
    tested in tests/embedded/orchestrator/test_semantics.py); either way the run completes."""
    run_dir = tmp_path / "run"
    process = start(*RUN, "--set", f"services.semantics={semantics}", "--set", "launcher.max_inactivity_s=3",
                    "--run-dir", str(run_dir))
    wait_for_episodes(process, run_dir, 1)
    environment = service_pid(run_dir, "environment")
    os.kill(environment, signal.SIGKILL)
    code, stderr = finish(process)
    assert code == 0, stderr
    assert "the environment service died (status -9); restarting it" in stderr, stderr
    launched = json.loads((run_dir / "launcher_stats.json").read_text())
    assert launched["trials_lost"] >= 1, launched
    assert launched["retries"] == launched["trials_lost"], launched
    assert [int(r["episode"]) for r in rows(run_dir / "metrics.csv")] == list(range(1, EPISODES + 1))
