"""``mtasp local`` writes the run folder of ``mtasp train``, and resumes a killed run exactly.

The folder is what the other commands read: ``mtasp plot`` draws its success panel from
``eval.csv``, ``mtasp eval`` loads its checkpoint, ``--from-goals`` trains on its ``goals.jsonl``.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mtasp.cli import main
from mtasp.learning.loop import run_algorithm1
from mtasp.learning.policy import RandomPolicy
from mtasp.run.goal_dataset import read_goal_dataset
from mtasp.run.metrics import BUDGET_AXES, read_table
from tests.helpers.services import REPO
from tests.learning.conftest import TINY, tiny_config
from tests.learning.toy import ToyTask

FETCH = [f"--set={item}" for item in (*TINY, "curriculum.n_teachers=2", "curriculum.goals_per_teacher=2",
                                      "curriculum.train_intern=true", "curriculum.eval_episodes=3")]


def test_local_run_writes_the_standard_run_folder(tmp_path: Path) -> None:
    pytest.importorskip("gymnasium_robotics")
    run = tmp_path / "fr"
    assert main(["local", "--preset", "fetch-reach-quick", "--run-dir", str(run), "--quiet", *FETCH]) == 0
    for name in ("config.yaml", "run.json", "eval.csv", "metrics.csv", "goals.jsonl", "plot.png",
                 "checkpoint/manifest.json"):
        assert (run / name).is_file(), name
    assert any((run / "tensorboard").iterdir())
    evals, metrics = read_table(run, "eval"), read_table(run, "metrics")
    assert [int(row["episode"]) for row in evals] == [0, 1, 2]
    assert all(row["success_rate"] != "" and row["intern_success_rate"] != "" for row in evals)
    assert set(BUDGET_AXES) <= set(evals[0])
    cpu = [float(row["cpu_s"]) for row in evals]
    assert cpu[0] > 0
    assert cpu == sorted(cpu)
    last = evals[-1]
    assert int(last["goals_proposed"]) == 2 * 4          # 2 episodes of N * m = 4 goals
    assert int(last["env_steps"]) == int(last["student_env_steps"]) + int(last["teacher_env_steps"])
    assert int(last["student_updates"]) == 2 * 4
    assert int(last["teacher_updates"]) > 0
    assert [int(row["episode"]) for row in metrics] == [1, 2]
    assert "coverage_teacher_1" in metrics[0]
    goals = read_goal_dataset(run)
    assert [(g.episode, g.teacher) for g in goals] == [(e, k) for e in range(2) for k in (0, 0, 1, 1)]
    # the other commands read it
    assert main(["plot", str(run)]) == 0
    assert main(["eval", str(run), "--episodes", "2"]) == 0
    offline = tmp_path / "fr-offline"
    assert main(["local", "--from-goals", str(run), "--run-dir", str(offline), "--quiet"]) == 0
    replayed = read_table(offline, "metrics")
    valid_per_episode = [sum(g.valid for g in goals if g.episode == e) for e in range(2)]
    assert [int(row["trials"]) for row in replayed] == [n for n in valid_per_episode if n]


def test_random_policy_is_one_evaluation_without_training(tmp_path: Path) -> None:
    pytest.importorskip("gymnasium_robotics")
    run = tmp_path / "random"
    assert main(["local", "--preset", "fetch-reach-quick", "--run-dir", str(run),
                 "--baseline", "random_policy", *FETCH]) == 0
    (row,) = read_table(run, "eval")
    assert int(row["episode"]) == 0
    assert int(row["env_steps"]) == 0
    assert 0.0 <= float(row["success_rate"]) <= 1.0
    assert not (run / "checkpoint").exists()


def test_the_oracle_baseline_is_the_ceiling_of_fetchreach(tmp_path: Path) -> None:
    pytest.importorskip("gymnasium_robotics")
    rates = {}
    for baseline in ("oracle", "random_policy"):
        run = tmp_path / baseline
        assert main(["local", "--preset", "fetch-reach-quick", "--run-dir", str(run), "--baseline", baseline,
                     *FETCH, "--set=curriculum.eval_episodes=20"]) == 0
        (row,) = read_table(run, "eval")
        rates[baseline] = float(row["success_rate"])
    assert rates["oracle"] == 1.0            # a straight reach gets every goal of the box in 50 steps
    assert rates["random_policy"] < 0.5      # the same 20 goals: only those near the start


def test_the_random_policy_draws_from_its_own_generator_not_the_goals() -> None:
    policy = RandomPolicy(ToyTask().spec, np.random.default_rng(1))
    # evaluate() hands each turn a generator seeded like its goal: the actions must not follow it
    first, second = (policy.act(None, 0.0, np.random.default_rng(7)) for _ in range(2))
    assert not np.array_equal(first, second)
    assert np.all(np.abs(first) <= 1.0)


class _KilledTask(ToyTask):
    """A toy task that dies (as if killed) at its ``die_at``-th reset: in the middle of an episode."""

    def __init__(self, die_at: int) -> None:
        super().__init__()
        self.resets, self.die_at = 0, die_at

    def reset(self, seed: int | None = None):
        self.resets += 1
        if self.resets == self.die_at:
            raise KeyboardInterrupt
        return super().reset(seed)


def test_a_killed_local_run_resumes_from_its_checkpoint_exactly(tmp_path: Path) -> None:
    config = tiny_config("toy-point", "curriculum.episodes=4", "curriculum.train_intern=true")
    whole = run_algorithm1(config, task=ToyTask(), out_dir=tmp_path / "whole", tensorboard=False)
    killed = tmp_path / "killed"
    # per episode: 2 + 2 evaluation resets (student, intern), then one reset per rollout (4):
    # die at the second rollout of episode 2, after the checkpoint of 2 episodes
    with pytest.raises(KeyboardInterrupt):
        run_algorithm1(config, task=_KilledTask(die_at=2 * 8 + 4 + 2), out_dir=killed, tensorboard=False)
    assert [int(r["episode"]) for r in read_table(killed, "metrics")] == [1, 2]
    assert json.loads((killed / "checkpoint" / "manifest.json").read_text())["episode"] == 2
    run_algorithm1(config, task=ToyTask(), out_dir=killed, resume=True, tensorboard=False)
    resumed = json.loads((killed / "run.json").read_text())["resumed"]
    assert [entry["from_episode"] for entry in resumed] == [2]

    def table(run: Path, name: str) -> list[dict]:
        with (run / f"{name}.csv").open() as handle:
            return [{k: v for k, v in row.items() if "wall" not in k and "cpu" not in k}
                    for row in csv.DictReader(handle)]

    for name in ("eval", "metrics"):
        assert table(killed, name) == table(tmp_path / "whole", name)
    assert (killed / "goals.jsonl").read_bytes() == (tmp_path / "whole" / "goals.jsonl").read_bytes()
    assert len(whole.rows) == 5


def test_resume_refuses_a_finished_run_and_conflicting_flags(tmp_path: Path, capsys) -> None:
    pytest.importorskip("gymnasium_robotics")
    run = tmp_path / "fr"
    assert main(["local", "--preset", "fetch-reach-quick", "--run-dir", str(run), "--quiet", *FETCH]) == 0
    assert main(["local", "--resume", str(run)]) == 2
    assert "has finished" in capsys.readouterr().err
    assert main(["local", "--resume", str(run), "--set", "seed=3"]) == 2
    assert "drop --set" in capsys.readouterr().err


@pytest.mark.slow
def test_the_distributed_offline_intern_trains_on_a_local_runs_goals(tmp_path: Path) -> None:
    """``mtasp train --from-goals`` (the Cogment stack) trains on what ``mtasp local`` recorded."""
    pytest.importorskip("gymnasium_robotics")
    run = tmp_path / "local"
    assert main(["local", "--preset", "fetch-reach-quick", "--run-dir", str(run), "--quiet", *FETCH]) == 0
    offline = tmp_path / "offline"
    argv = [sys.executable, "-m", "mtasp", "train", "--from-goals", str(run), "--run-dir", str(offline),
            "--no-progress"]
    result = subprocess.run(argv, capture_output=True, text=True, cwd=REPO, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    valid_episodes = {g.episode for g in read_goal_dataset(run) if g.valid}
    assert [int(row["episode"]) for row in read_table(offline, "metrics")] == list(
        range(1, len(valid_episodes) + 1))
    assert read_table(offline, "eval")[-1]["success_rate"] != ""


def test_a_local_run_holds_its_folder_so_overwrite_and_resume_refuse_it(tmp_path: Path, capsys) -> None:
    """``mtasp local`` takes the run folder's lock (mtasp.run.lock), as the Cogment trainer does: a
    second ``--overwrite`` or ``--resume`` of a folder in use is refused and removes nothing."""
    from mtasp.run import lock as run_lock

    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.csv").write_text("episode\n1\n")
    with run_lock.holding(run, 0.0):
        assert main(["local", "--preset", "fetch-reach-quick", "--run-dir", str(run), "--overwrite",
                     "--quiet"]) == 2
        assert "is in use" in capsys.readouterr().err
        assert main(["local", "--resume", str(run), "--quiet"]) == 2
        assert "is in use" in capsys.readouterr().err
    assert (run / "metrics.csv").read_text() == "episode\n1\n"
