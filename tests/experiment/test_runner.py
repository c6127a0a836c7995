"""``mtasp experiment run``, killed with SIGKILL mid-grid and rerun: finished cells are skipped,
the killed cell resumes from its checkpoint, and the grid completes with each episode once."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import psutil
import pytest
import yaml

from mtasp.run.metrics import read_table
from tests.helpers.services import REPO, wait_until

TINY = ["td3.batch_size=16", "network.hidden_sizes=[32,32]", "buffer.hindsight=none",
        "curriculum.teacher_steps=4", "curriculum.student_steps=6", "curriculum.demo_batch_size=8",
        "curriculum.student_updates_per_episode=2", "curriculum.teacher_updates_per_goal=1",
        "curriculum.eval_every=5", "curriculum.eval_episodes=2", "curriculum.eval_seed=7"]
SLOW_EPISODES = 150


def _spec(tmp_path: Path, *extra: dict) -> Path:
    spec = {"name": "killed", "preset": "fetch-reach-quick", "set": TINY, "goals_per_episode": 2,
            "seeds": [1],
            "configs": [{"name": "fast", "baseline": "no_curriculum", "set": ["curriculum.episodes=2"]},
                        {"name": "slow", "teachers": 2, "set": [f"curriculum.episodes={SLOW_EPISODES}"]},
                        *extra]}
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def _runner(tmp_path: Path) -> list[str]:
    return [sys.executable, "-m", "mtasp", "experiment", "run", str(_spec(tmp_path)), "--work",
            str(tmp_path / "work"), "--results", str(tmp_path / "results"), "--no-progress"]


def _checkpointed_episode(run_dir: Path) -> int:
    try:
        return json.loads((run_dir / "checkpoint" / "manifest.json").read_text())["episode"]
    except (OSError, ValueError, KeyError):
        return -1


@pytest.mark.slow
def test_a_killed_grid_resumes_its_killed_cell_and_skips_finished_ones(tmp_path: Path) -> None:
    pytest.importorskip("gymnasium_robotics")
    fast = tmp_path / "results" / "fast" / "seed1" / "summary.json"
    slow_run = tmp_path / "work" / "slow" / "seed1"
    runner = subprocess.Popen(_runner(tmp_path), cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        wait_until(lambda: fast.is_file() and _checkpointed_episode(slow_run) >= 3, 300,
                   "the fast cell's result and a checkpoint of the slow cell")
        cells = psutil.Process(runner.pid).children(recursive=True)
        os.kill(runner.pid, signal.SIGKILL)
        runner.wait(30)
        _, alive = psutil.wait_procs(cells, timeout=30)   # the cells die with the runner
        assert not alive
    finally:
        if runner.poll() is None:
            runner.kill()
    killed_at = _checkpointed_episode(slow_run)
    assert 3 <= killed_at < SLOW_EPISODES
    assert not (tmp_path / "results" / "slow").exists()
    fast_result = fast.stat().st_mtime_ns

    done = subprocess.run(_runner(tmp_path), cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert fast.stat().st_mtime_ns == fast_result                 # skipped, not rerun
    log = (tmp_path / "work" / "slow" / "seed1.log").read_text()
    assert f"--resume {slow_run}" in log
    resumed = json.loads((slow_run / "run.json").read_text())["resumed"]
    assert [entry["from_episode"] for entry in resumed] == [killed_at]
    episodes = [int(row["episode"]) for row in read_table(slow_run, "metrics")]
    assert episodes == list(range(1, SLOW_EPISODES + 1))     # each episode once
    summary = json.loads((tmp_path / "results" / "slow" / "seed1" / "summary.json").read_text())
    assert summary["final_budget"]["episode"] == SLOW_EPISODES
    assert summary["final_budget"]["goals_proposed"] == 2 * SLOW_EPISODES

    again = subprocess.run(_runner(tmp_path), cwd=REPO, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0
    for name, started in (("fast", 1), ("slow", 2)):  # nothing started again
        lines = (tmp_path / "work" / name / "seed1.log").read_text().splitlines()
        assert sum(line.startswith("$ ") for line in lines) == started, name


def test_start_for_lets_the_running_cell_finish_and_leaves_the_rest(tmp_path: Path, monkeypatch) -> None:
    """Once ``--start-for`` is over no cell starts; the one running finishes and is collected.
    The clock is the runner's own, advanced past the limit as the first cell starts."""
    from mtasp.experiment import runner
    from mtasp.experiment.spec import load_spec

    now = [0.0]
    monkeypatch.setattr(runner.time, "monotonic", lambda: now[0])
    start = runner._start

    def start_and_run_out_of_time(grid, cell):
        now[0] = 3600.0
        return start(grid, cell)

    monkeypatch.setattr(runner, "_start", start_and_run_out_of_time)
    grid = runner.Grid(load_spec(_spec(tmp_path)), tmp_path / "results", tmp_path / "work")
    assert runner.run_grid(grid, jobs=1, progress=False, start_for_s=60.0) == runner.CELLS_LEFT
    assert (tmp_path / "results" / "fast" / "seed1" / "summary.json").is_file()
    assert not (tmp_path / "work" / "slow").exists()  # never started


def test_a_cell_another_sitting_runs_is_left_to_it_with_its_offline_cell(tmp_path: Path, capsys) -> None:
    """Two sittings of one grid at once: a cell whose run folder a live trainer holds is neither
    resumed nor overwritten under it, and the offline cell that needs its goals waits too."""
    pytest.importorskip("gymnasium_robotics")
    from mtasp.experiment import runner
    from mtasp.experiment.spec import load_spec
    from mtasp.run import lock as run_lock

    spec = load_spec(_spec(tmp_path, {"name": "slow-offline", "offline_from": "slow"}))
    grid = runner.Grid(spec, tmp_path / "results", tmp_path / "work")
    slow_run = tmp_path / "work" / "slow" / "seed1"
    slow_run.mkdir(parents=True)
    (slow_run / "metrics.csv").write_text("episode\n1\n")   # the other sitting's work so far
    with run_lock.holding(slow_run, 0.0):
        assert runner.run_grid(grid, jobs=1, progress=False) == runner.CELLS_LEFT
    assert (tmp_path / "results" / "fast" / "seed1" / "summary.json").is_file()
    assert (slow_run / "metrics.csv").read_text() == "episode\n1\n"   # untouched
    assert not (tmp_path / "work" / "slow" / "seed1.log").exists()     # never started here
    assert not (tmp_path / "work" / "slow-offline").exists()
    assert set(grid.elsewhere) == {"slow/seed1", "slow-offline/seed1"}
    left = f"cell slow/seed1 was left to another sitting (process {os.getpid()} runs it)"
    assert left in capsys.readouterr().err


def test_a_cell_that_takes_no_slot_frees_it_for_the_next_at_once(tmp_path: Path, monkeypatch) -> None:
    """Two jobs; the first cell is left to another sitting and the second starts: the third runs
    beside it, its slot filled before the runner waits on the running cell."""
    pytest.importorskip("gymnasium_robotics")
    from mtasp.experiment import runner
    from mtasp.experiment.spec import load_spec
    from mtasp.run import lock as run_lock

    quick = {"baseline": "no_curriculum", "set": ["curriculum.episodes=2"]}
    spec_file = tmp_path / "spec.yaml"
    spec_file.write_text(yaml.safe_dump({
        "name": "slots", "preset": "fetch-reach-quick", "set": TINY, "goals_per_episode": 2, "seeds": [1],
        "configs": [{"name": name, **quick} for name in ("held", "second", "third")]}))
    grid = runner.Grid(load_spec(spec_file), tmp_path / "results", tmp_path / "work")
    reap, side_by_side = runner._reap, []

    def reap_counting(grid, running, bar):
        side_by_side.append(sorted(cell.key for cell, _ in running.values()))
        return reap(grid, running, bar)

    monkeypatch.setattr(runner, "_reap", reap_counting)
    held = tmp_path / "work" / "held" / "seed1"
    held.mkdir(parents=True)
    with run_lock.holding(held, 0.0):
        assert runner.run_grid(grid, jobs=2, progress=False) == runner.CELLS_LEFT
    assert side_by_side[0] == ["second/seed1", "third/seed1"]
    assert set(grid.elsewhere) == {"held/seed1"}


@pytest.mark.slow
def test_an_offline_cell_runs_from_its_sources_archived_goals_once_work_is_gone(tmp_path: Path) -> None:
    """The source's result keeps its goals (``goals.jsonl.gz``); one collected before that gets them
    on the next run; and an offline cell then runs in a later sitting with no work folder left."""
    pytest.importorskip("gymnasium_robotics")
    import shutil

    from mtasp.experiment import runner
    from mtasp.experiment.spec import load_spec
    from mtasp.run.goal_dataset import read_goal_dataset

    spec_file = tmp_path / "spec.yaml"
    spec_file.write_text(yaml.safe_dump({
        "name": "archive", "preset": "fetch-reach-quick", "set": [*TINY, "curriculum.episodes=2"],
        "goals_per_episode": 2, "seeds": [1],
        "configs": [{"name": "source", "teachers": 1},
                    {"name": "source-offline", "offline_from": "source"}]}))
    results, work = tmp_path / "results", tmp_path / "work"

    def run_grid() -> int:
        return runner.run_grid(runner.Grid(load_spec(spec_file), results, work), jobs=1, progress=False)

    assert run_grid() == 0
    archive = results / "source" / "seed1" / "goals.jsonl.gz"
    recorded = [r.to_json() for r in read_goal_dataset(work / "source" / "seed1")]
    assert [r.to_json() for r in read_goal_dataset(archive)] == recorded

    archive.unlink()                      # a result collected before results kept the goals
    assert run_grid() == 0
    assert [r.to_json() for r in read_goal_dataset(archive)] == recorded

    shutil.rmtree(work)                   # a later sitting, on another machine
    offline_result = results / "source-offline" / "seed1"
    first_eval = _untimed(offline_result / "eval.csv")
    shutil.rmtree(offline_result)
    assert run_grid() == 0
    assert _untimed(offline_result / "eval.csv") == first_eval   # the same goals, the same run
    log = (work / "source-offline" / "seed1.log").read_text()
    assert f"--from-goals {results / 'source' / 'seed1'}" in log
    config = yaml.safe_load((offline_result / "config.yaml").read_text())
    assert config["offline"]["goals"] == str(archive.resolve())


def _untimed(table: Path) -> list[dict[str, str]]:
    """A table's rows without its clock columns (wall and CPU seconds differ between two runs)."""
    import csv

    with table.open(newline="") as handle:
        return [{k: v for k, v in row.items() if not k.endswith("_s")} for row in csv.DictReader(handle)]


def test_the_dry_run_shows_an_offline_cell_waiting_until_its_source_is_done(tmp_path: Path) -> None:
    """A killed source cell leaves a partial goals.jsonl: its offline cell still waits for it."""
    from mtasp.experiment.results import SUMMARY

    spec = _spec(tmp_path, {"name": "slow-offline", "offline_from": "slow"})
    work, results = tmp_path / "work", tmp_path / "results"
    dry_run = [sys.executable, "-m", "mtasp", "experiment", "run", str(spec), "--work", str(work),
               "--results", str(results), "--dry-run"]

    def offline_line() -> str:
        out = subprocess.run(dry_run, cwd=REPO, capture_output=True, text=True, check=True).stdout
        return next(line for line in out.splitlines() if line.startswith("slow-offline/seed1"))

    slow_run = work / "slow" / "seed1"
    slow_run.mkdir(parents=True)
    (slow_run / "goals.jsonl").write_text('{"episode": 0}\n')   # the killed cell's first goals
    assert "waits for slow/seed1" in offline_line()
    (results / "slow" / "seed1").mkdir(parents=True)
    (results / "slow" / "seed1" / SUMMARY).write_text("{}")     # now the source is done
    line = offline_line()
    assert "to run" in line
    assert f"--from-goals {slow_run}" in line
