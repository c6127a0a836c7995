"""Interns end to end, and their command-line errors (unit tests: tests/trial, tests/intern).

The live intern attaches to a real ``mtasp train`` run as a client actor (separate
processes on 127.0.0.1), is killed with SIGKILL, attaches again and stays to the end; the
offline intern trains with ``mtasp train --from-goals`` on a recorded dataset.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from mtasp.intern import lease
from tests.distributed.test_end_to_end import QUICK, mtasp, rows
from tests.helpers.services import REPO, wait_until
from tests.intern.test_offline import _write_dataset

pytest.importorskip("gymnasium_robotics")


def test_from_goals_without_a_dataset_names_the_missing_file(tmp_path: Path):
    source = _write_dataset(tmp_path / "src", 1, 1, [])
    (source / "goals.jsonl").unlink()
    result = mtasp("train", "--from-goals", str(source), "--run-dir", str(tmp_path / "new"), timeout=60)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert "goals.jsonl does not exist" in result.stderr
    assert str(source.resolve()) in result.stderr
    assert not (tmp_path / "new").exists()


def test_from_goals_with_another_tasks_dataset_names_the_file(tmp_path: Path):
    source = _write_dataset(tmp_path / "src", 1, 1, [])
    result = mtasp("train", "--from-goals", str(source), "--preset", "driving-block",
                   "--run-dir", str(tmp_path / "new"), timeout=60)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    line = result.stderr.strip().splitlines()[-1]
    assert "goals.jsonl" in line, line
    assert "fetch-reach" in line, line
    assert "driving-block" in line, line


def test_an_intern_for_a_run_that_does_not_exist_gets_a_clear_error(tmp_path: Path):
    result = mtasp("intern", "--run", str(tmp_path / "no-such-run"), timeout=60)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    missing = tmp_path / "no-such-run"
    assert result.stderr.strip() == (f"mtasp intern: error: no run at {missing} (no config.yaml): give the "
                                     "folder of a run started with mtasp train")


# --------------------------------------------------------------------------- the offline intern learns


@pytest.mark.slow
def test_an_offline_intern_trained_from_recorded_goals_beats_an_untrained_one(tmp_path: Path):
    # The easiest FetchReach setting that learns in seconds: many updates per recorded goal. The
    # attempts interleave as the stack schedules them, so runs differ; with 100 updates an episode
    # (2,000 in all) the final success was 0.05-0.1 against the untrained 0.05, with 250 it was
    # 0.55-0.85 and with 400 it was 1.0 in each of six runs, in about the same wall time (35-45 s).
    learn = ["--set", "td3.batch_size=64", "--set", "curriculum.student_updates_per_episode=400",
             "--set", "curriculum.eval_episodes=20"]
    source = _write_dataset(tmp_path / "src", episodes=20, per_episode=6,
                            overrides=["curriculum.eval_every=20"])
    new = tmp_path / "offline"
    result = mtasp("train", "--from-goals", str(source), "--run-dir", str(new), "--no-progress", *learn,
                   timeout=240)
    assert result.returncode == 0, result.stderr
    config = yaml.safe_load((new / "config.yaml").read_text())
    assert config["curriculum"]["mode"] == "none"
    assert config["curriculum"]["episodes"] == 20
    assert config["offline"]["goals"] == str((source / "goals.jsonl").resolve())
    trained = json.loads((new / "trainer_stats.json").read_text())
    assert trained["trials_offline"] == 20 * 6
    assert trained["errors"] == []
    assert sorted(p.name for p in (new / "checkpoint" / "weights").glob("*")) == ["student.safetensors"]
    evals = rows(new / "eval.csv")
    untrained, final = float(evals[0]["success_rate"]), float(evals[-1]["success_rate"])
    assert int(evals[0]["episode"]) == 0
    assert int(evals[-1]["episode"]) == 20
    assert final >= untrained + 0.5, evals  # at least half the goals more: learning, not noise


# --------------------------------------------------------------------------- the live intern


# QUICK's N = 2, m = 2, 3 evaluation trials; evaluations every 10 episodes and after episode 0. Episodes
# take well under a second here: 60 leave the intern time to start, attach, learn, die and attach again
# on a loaded machine (with 40, the run sometimes ended first there, its interns starting in 10 s).
EPISODES, TRIALS_PER_EPISODE, EVAL_EVERY, EVAL_EPISODES = 60, 4, 10, 3
EVAL_ROUNDS = EPISODES // EVAL_EVERY + 1


def _json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _start_intern(run_dir: Path, log: Path) -> subprocess.Popen:
    with log.open("a") as out:
        return subprocess.Popen([sys.executable, "-m", "mtasp", "intern", "--run", str(run_dir)], cwd=REPO,
                                stdout=out, stderr=subprocess.STDOUT,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})


def _lease_passed_to(intern: subprocess.Popen, run_dir: Path, run_id: str) -> bool:
    """Whether ``intern`` holds the run's lease yet; until it does, this process holds it."""
    held = lease.read_lease(run_dir)
    if held is not None and held.pid == intern.pid:
        return True
    if intern.poll() is None:
        lease.write_lease(run_dir, run_id)
    return False


@pytest.mark.slow
@pytest.mark.parametrize("semantics", ["embedded", "official"])  # the orchestrator's, both
def test_a_live_intern_attaches_mid_run_learns_and_a_kill_does_not_disturb_the_run(tmp_path: Path,
                                                                                   semantics: str):
    run_dir = tmp_path / "run"
    # A join window wide enough for a loaded CI machine; trials without an intern never wait on it.
    argv = [sys.executable, "-m", "mtasp", "train", *QUICK, "--set", f"services.semantics={semantics}",
            "--set", f"curriculum.episodes={EPISODES}",
            "--set", f"curriculum.eval_every={EVAL_EVERY}", "--set", "launcher.intern_join_timeout_s=10",
            "--run-dir", str(run_dir), "--no-progress"]
    train = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    interns: list[subprocess.Popen] = []
    log = tmp_path / "intern.log"
    stats = run_dir / "intern" / "stats.json"
    try:
        wait_until(lambda: rows_of(run_dir) >= 1 or train.poll() is not None, 120, "the first episode")
        assert train.poll() is None, train.communicate()[1]
        interns.append(_start_intern(run_dir, log))
        wait_until(lambda: lease.intern_attached(run_dir, _json(run_dir / "run.json")["run_id"])
                   or interns[0].poll() is not None, 60, "the intern's lease")
        attached_at = rows_of(run_dir)
        # Goals within the next episode: it plays an attempt before two more episodes end.
        wait_until(lambda: _json(stats).get("attempts", 0) >= 1 or train.poll() is not None, 90,
                   "the intern's first attempt")
        assert _json(stats).get("attempts", 0) >= 1, log.read_text()[-3000:]
        first_attempt = _json(stats)["first_episode"]
        # Its transitions reach its learner: a replay buffer and an update round (N * m attempts).
        wait_until(lambda: _json(stats).get("updates", 0) >= 1 or train.poll() is not None, 120,
                   "the intern's first update")
        first = _json(stats)
        assert first["transitions"] > 0, first
        assert first["updates"] >= 1, first
        assert first["version"] >= 1, first
        interns[0].send_signal(signal.SIGKILL)
        interns[0].wait(30)
        # Attach again; this one stays until the run ends, and scores itself at each evaluation.
        # Until it holds the lease the test holds it for it: each training trial then waits for
        # an intern to join (docs/interns.md), so the run cannot end before this one attaches.
        interns.append(_start_intern(run_dir, log))
        run_id = _json(run_dir / "run.json")["run_id"]
        wait_until(lambda: _lease_passed_to(interns[1], run_dir, run_id) or train.poll() is not None, 120,
                   "the second intern's lease")
        _, stderr = train.communicate(timeout=240)
        assert train.returncode == 0, stderr
        assert interns[1].wait(60) == 0, log.read_text()[-3000:]
    finally:
        for process in [train, *interns]:
            if process.poll() is None:
                process.kill()
                process.wait()
    launched = _json(run_dir / "launcher_stats.json")
    trained = _json(run_dir / "trainer_stats.json")
    # The same trials and metrics as a run without an intern (tests/distributed/test_end_to_end.py).
    expected = EPISODES * TRIALS_PER_EPISODE + EVAL_ROUNDS * EVAL_EPISODES
    assert launched["trials_started"] == launched["trials_ended"] == trained["trials"] == expected
    assert trained["errors"] == []
    assert trained.get("trials_failed", 0) == 0
    assert [int(r["episode"]) for r in rows(run_dir / "metrics.csv")] == list(range(1, EPISODES + 1))
    assert launched["intern_slots"] >= 2 * TRIALS_PER_EPISODE
    # Goals within the next episode: the launcher offers the slot in the episode running when the
    # lease appeared (or the one after), and the intern plays the first trial offered or the next.
    assert attached_at <= launched["first_intern_episode"] <= attached_at + 2, launched
    assert first_attempt <= launched["first_intern_episode"] + 1, (first_attempt, launched)
    assert "intern" not in trained["learner_versions"]  # the trainer never learned from the intern
    assert "resumed from" in log.read_text()  # the second intern went on from the first one's weights
    intern_evals = rows(run_dir / "intern" / "eval.csv")
    assert intern_evals
    assert int(intern_evals[-1]["episode"]) == EPISODES
    assert all(0.0 <= float(r["intern_success_rate"]) <= 1.0 for r in intern_evals)
    run_evals = {r["episode"]: r["success_rate"] for r in rows(run_dir / "eval.csv")}
    assert all(run_evals[r["episode"]] == r["success_rate"] for r in intern_evals)
    assert (run_dir / "intern" / "plot.png").read_bytes()[:4] == b"\x89PNG"
    assert (run_dir / "intern" / "checkpoint" / "weights" / "intern.safetensors").is_file()
    assert not lease.lease_path(run_dir).exists()  # the last intern released its lease


def rows_of(run_dir: Path) -> int:
    path = run_dir / "metrics.csv"
    return len(rows(path)) if path.exists() else 0
