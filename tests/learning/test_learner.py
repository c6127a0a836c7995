"""MTASPLearner and the in-process loop: what is stored from a rollout, the update budget,
the success rate, the baselines, publishing, and save/load."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import safetensors.torch
import torch

from mtasp.learning import weights
from mtasp.learning.learner import MTASPLearner
from mtasp.learning.loop import baseline_config, collect_rollout, evaluate, run_algorithm1
from mtasp.learning.policy import Policy
from tests.learning.conftest import tiny_config
from tests.learning.toy import ToyTask


class Scripted:
    """A stand-in policy: a fixed action, or (``seek``) straight at the desired goal."""

    version = 0

    def __init__(self, action: tuple[float, float] = (0.0, 0.0), seek: bool = False) -> None:
        self.action, self.seek = np.asarray(action, np.float32), seek

    def act(self, obs, explore_sigma, rng) -> np.ndarray:
        if self.seek:
            return np.clip((obs.desired_goal - obs.achieved_goal) * 10, -1, 1)
        return self.action


def _learner(config, task):
    return MTASPLearner(task.spec, config, success_fn=task.is_success)


def test_a_valid_goal_stores_teacher_student_and_demonstration_transitions() -> None:
    task, config = ToyTask(), tiny_config()
    learner = _learner(config, task)
    rollout = collect_rollout(task, Scripted((0.5, 0.0)), Scripted(seek=True), config.curriculum,
                              seed=3, rng=np.random.default_rng(0), explore_sigma=0.0)
    assert rollout.goal_valid
    assert rollout.student_success
    learner.observe(rollout)
    teacher = learner.agents["teacher/0"].buffer.contents()
    assert len(teacher["reward"]) == config.curriculum.teacher_steps
    assert teacher["reward"][-1] == -config.curriculum.alpha  # the student reached it
    student = learner.agents["student"].buffer.contents()
    assert len(student["reward"]) == rollout.student.steps
    assert student["reward"][-1] == 1.0
    demos = learner.demos.contents()
    assert 0 < len(demos["reward"]) <= rollout.teacher.steps
    assert demos["terminated"][-1]
    np.testing.assert_allclose(demos["goal"], np.repeat(rollout.goal[None], len(demos["goal"]), 0))


@pytest.mark.parametrize(("hindsight", "extra"), [("final", 1), ("future", 4)])
def test_hindsight_adds_relabelled_copies_of_the_attempt(hindsight: str, extra: int) -> None:
    task = ToyTask()
    config = tiny_config("toy-point", f"buffer.hindsight={hindsight}", "buffer.hindsight_goals=4")
    learner = _learner(config, task)
    # the student stands still: a failed attempt of student_steps steps
    rollout = collect_rollout(task, Scripted((0.5, 0.0)), Scripted((0.0, 0.0)), config.curriculum,
                              seed=3, rng=np.random.default_rng(0), explore_sigma=0.0)
    assert rollout.goal_valid
    assert not rollout.student_success
    learner.observe(rollout)
    steps = rollout.student.steps
    stored = learner.agents["student"].buffer.contents()
    if hindsight == "final":  # relabelled with where it stood: reached at once, cut after one step
        assert len(stored["reward"]) == steps + 1
        assert stored["reward"][-1] == 1.0
    else:
        assert len(stored["reward"]) == steps + steps * extra
        assert stored["reward"][steps:].all()  # standing still, every later goal is reached


def test_an_invalid_goal_costs_the_teacher_gamma_and_the_student_does_not_attempt_it() -> None:
    task, config = ToyTask(), tiny_config("toy-point", "curriculum.teacher_steps=20")
    learner = _learner(config, task)
    rollout = collect_rollout(task, Scripted((1.0, 1.0)), Scripted(seek=True), config.curriculum,
                              seed=3, rng=np.random.default_rng(0), explore_sigma=0.0)
    assert not rollout.goal_valid
    assert rollout.student is None
    learner.observe(rollout)
    assert learner.agents["teacher/0"].buffer.contents()["reward"][-1] == -config.curriculum.gamma
    assert len(learner.agents["student"].buffer) == 0
    assert len(learner.demos) == 0


def test_success_rate_is_successes_over_evaluation_episodes() -> None:
    task = ToyTask()
    seeds = np.arange(10)
    assert evaluate(task, Scripted(seek=True), 10, 30, seeds) == 1.0
    assert evaluate(task, Scripted((0.0, 0.0)), 10, 30, seeds) < 0.5


@pytest.mark.parametrize("shape", [(1, 4), (4, 1), (2, 2)])
def test_student_update_count_does_not_depend_on_the_number_of_teachers(shape) -> None:
    n, m = shape
    config = tiny_config("toy-point", f"curriculum.n_teachers={n}", f"curriculum.goals_per_teacher={m}",
                         "curriculum.episodes=3", "curriculum.teacher_steps=4", "td3.batch_size=1")
    learner = run_algorithm1(config, task=ToyTask()).learner
    c = config.curriculum
    teacher_updates = sum(learner.counters[f"teacher/{k}_updates"] for k in range(n))
    # with minibatches of 1, every buffer is ready after the first rollout: 3 full rounds
    assert learner.counters["student_updates"] == 3 * c.student_updates_per_episode
    assert teacher_updates == 3 * n * m * c.teacher_updates_per_goal
    assert learner.counters["rollouts"] == 3 * 4


def test_baselines_keep_the_goals_per_episode() -> None:
    config = tiny_config("toy-point", "curriculum.n_teachers=4", "curriculum.goals_per_teacher=2")
    single = baseline_config(config, "single_teacher").curriculum
    assert (single.n_teachers, single.goals_per_teacher) == (1, 8)
    none = baseline_config(config, "no_curriculum")
    result = run_algorithm1(none, task=ToyTask())
    assert [name for name in result.learner.agents] == ["student"]
    assert result.learner.counters["teacher_env_steps"] == 0
    assert result.learner.counters["rollouts"] == 2 * 8
    assert len(result.learner.demos) == 0


def test_published_bytes_drive_an_actor_policy_like_the_learner(tmp_path) -> None:
    task = ToyTask()
    result = run_algorithm1(tiny_config("toy-point", "curriculum.train_intern=true"), task=task,
                            out_dir=tmp_path)
    learner = result.learner
    assert learner.versions() == {"teacher/0": 2, "student": 2, "intern": 2}
    policy = Policy(task.spec, "student", learner.config.network)
    policy.load_bytes(learner.policy_bytes("student"))
    assert policy.version == 2
    task.reset(5)
    task.set_goal(np.array([0.3, 0.3], np.float32))
    obs = task.observe()
    x = np.concatenate([obs.vector, obs.desired_goal])[None]
    with torch.no_grad():
        expected = learner.agents["student"].td3.policy(torch.from_numpy(x)).numpy()[0]
    np.testing.assert_allclose(policy.act(obs, 0.0, None), expected, atol=1e-6)
    # the run folder: config next to results, weights as safetensors
    names = sorted(p.name for p in (tmp_path / "checkpoint" / "weights").iterdir())
    assert names == ["intern.safetensors", "student.safetensors", "teacher-0.safetensors"]
    assert (tmp_path / "config.yaml").exists()
    assert (tmp_path / "metrics.csv").exists()
    assert len((tmp_path / "eval.csv").read_text().splitlines()) == 1 + len(result.rows)


def test_save_and_load_restore_every_agent(tmp_path) -> None:
    task = ToyTask(with_map=True)
    config = tiny_config("toy-map", "curriculum.n_teachers=2", "curriculum.goals_per_teacher=1")
    trained = run_algorithm1(config, task=task).learner
    trained.save(tmp_path)
    fresh = _learner(dataclasses.replace(config, seed=99), task)
    fresh.load(tmp_path)
    assert fresh.versions() == trained.versions()
    for name in trained.agents:  # (safetensors headers need not be byte-identical)
        saved, loaded = trained.policy_bytes(name), fresh.policy_bytes(name)
        assert weights.metadata_of(saved) == weights.metadata_of(loaded)
        a, b = safetensors.torch.load(saved), safetensors.torch.load(loaded)
        assert a.keys() == b.keys()
        assert all(torch.equal(a[k], b[k]) for k in a)
    other = tiny_config("toy-map", "network.hidden_sizes=[8]")
    with pytest.raises(ValueError, match="does not fit"):
        _learner(other, task).load(tmp_path)
