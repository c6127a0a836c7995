"""Resuming (mtasp.run.resume) in-process: what the checkpoint vouches for is kept, the rest cut."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from mtasp.errors import UserError
from mtasp.run.checkpoint import TrainerState, save_checkpoint
from mtasp.run.goal_dataset import GoalDatasetWriter
from mtasp.run.metrics import MetricsLog
from mtasp.run.resume import check_goal_dataset, cut_goal_dataset, plan_resume
from tests.run.test_checkpoint import _config, _filled_learner
from tests.run.test_goal_dataset import record

TASK = "fetch-reach"


def goals_file(run_dir: Path, count: int) -> tuple[Path, list[int]]:
    """``count`` goal records; the byte length after each."""
    path, ends = run_dir / "goals.jsonl", []
    with GoalDatasetWriter(path) as writer:
        for i in range(count):
            writer.append([record(i)])
            ends.append(writer.size())
    return path, ends


def state(episode: int, records: int, ends: list[int]) -> TrainerState:
    return TrainerState(episode=episode, goal_records=records, goal_bytes=ends[records - 1] if records else 0)


def test_the_records_the_checkpoint_vouches_for_are_kept_and_the_rest_cut(tmp_path: Path):
    path, ends = goals_file(tmp_path, 5)
    point = state(2, 3, ends)
    kept = check_goal_dataset(path, TASK, point)
    assert [r.trial for r in kept] == ["t0", "t1", "t2"]
    assert path.stat().st_size == ends[-1]  # checking changes nothing
    cut_goal_dataset(path, point)
    assert path.stat().st_size == ends[2]


def test_a_torn_or_corrupt_tail_after_the_checkpoints_part_is_cut_anyway(tmp_path: Path):
    path, ends = goals_file(tmp_path, 3)
    with path.open("ab") as handle:
        handle.write(b"not json\n{\"torn")
    assert [r.trial for r in check_goal_dataset(path, TASK, state(1, 2, ends))] == ["t0", "t1"]


@pytest.mark.parametrize(("damage", "complaint"), [
    ("corrupt a kept line", r"goals.jsonl:2: not a goal record"),
    ("cut inside the kept part", r"does not match the checkpoint of episode 1 \(3 records"),
    ("another task's goals", r"goals.jsonl:1: a goal of task 'fetch-reach', but this run's task is "
                             r"'fetch-push'"),
    ("no file", r"goals.jsonl is missing, but the checkpoint \(episode 1\) says it holds 3 goals"),
])
def test_a_dataset_that_does_not_match_the_checkpoint_is_named_and_left_alone(tmp_path: Path, damage: str,
                                                                             complaint: str):
    path, ends = goals_file(tmp_path, 4)
    task = "fetch-push" if damage == "another task's goals" else TASK
    if damage == "corrupt a kept line":
        lines = path.read_bytes().splitlines(keepends=True)
        lines[1] = b"x" * (len(lines[1]) - 1) + b"\n"  # same length: only the content is wrong
        path.write_bytes(b"".join(lines))
    elif damage == "cut inside the kept part":
        path.write_bytes(path.read_bytes()[:ends[1] + 5])
    elif damage == "no file":
        path.unlink()
    before = path.read_bytes() if path.exists() else None
    with pytest.raises(UserError, match=complaint):
        check_goal_dataset(path, task, state(1, 3, ends))
    assert (path.read_bytes() if path.exists() else None) == before


def test_without_a_checkpoint_a_resume_starts_at_episode_0_and_keeps_nothing(tmp_path: Path):
    goals_file(tmp_path, 2)  # goals of an episode 0 that never reached its checkpoint
    point = plan_resume(tmp_path, _config())
    assert (point.episode, point.has_checkpoint, point.goals) == (0, False, [])


def test_a_checkpoint_keeps_the_metrics_of_its_episodes_and_the_evaluations_before_it(tmp_path: Path):
    config = _config()
    _, ends = goals_file(tmp_path, 4)
    save_checkpoint(tmp_path, _filled_learner(config), state(2, 3, ends), buffer_tail=100)
    metrics = MetricsLog(tmp_path, tensorboard=False)
    for episode in (1, 2, 3):  # episode 3 trained after the checkpoint: it runs again
        metrics.add("metrics", {"episode": episode, "coverage": 0.1})
    for episode in (0, 2):     # the round at 2 runs again, on the same weights
        metrics.add("eval", {"episode": episode, "success_rate": 0.5})
    metrics.close()
    point = plan_resume(tmp_path, config)
    assert point.has_checkpoint
    assert point.episode == 2
    assert [r.trial for r in point.goals] == ["t0", "t1", "t2"]
    assert [row["episode"] for row in point.rows["metrics"]] == ["1", "2"]
    assert [row["episode"] for row in point.rows["eval"]] == ["0"]


def test_a_checkpoint_of_another_task_is_refused(tmp_path: Path):
    config = _config()
    save_checkpoint(tmp_path, _filled_learner(config), TrainerState(episode=1), buffer_tail=100)
    with pytest.raises(UserError, match=r"a checkpoint of task 'fetch-reach', but .*config.yaml says "
                                        r"'driving-block'"):
        plan_resume(tmp_path, dataclasses.replace(config, task="driving-block"))


def test_a_run_that_went_on_without_its_checkpoint_is_not_restarted_silently(tmp_path: Path):
    metrics = MetricsLog(tmp_path, tensorboard=False)
    metrics.add("metrics", {"episode": 1, "coverage": 0.1})
    metrics.close()
    with pytest.raises(UserError, match=r"checkpoint is missing, but the run went on \(1 episodes"):
        plan_resume(tmp_path, _config())


def test_an_algorithm_setting_edited_since_the_checkpoint_is_named_and_episodes_may_grow(tmp_path: Path):
    config = _config()
    save_checkpoint(tmp_path, _filled_learner(config), TrainerState(episode=1), buffer_tail=100)
    edited = dataclasses.replace(config, td3=dataclasses.replace(config.td3, tau=0.5))
    with pytest.raises(UserError, match=r"td3\.tau: 0\.05 in the checkpoint, 0\.5 now"):
        plan_resume(tmp_path, edited)
    longer = dataclasses.replace(config, curriculum=dataclasses.replace(config.curriculum, episodes=999))
    assert plan_resume(tmp_path, longer).episode == 1
