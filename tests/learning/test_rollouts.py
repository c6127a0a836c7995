"""Lockstep rollouts equal one-after-another rollouts: same seeds, same policies.

An episode is played twice with the same learner's policies, once rollout by rollout on
one simulator and once in lockstep (one simulator per rollout, one batched forward pass
per role per step); every rollout, the rewards and transitions the learner derives from
them, and the whole in-process run must agree. Discrete outcomes (goals' validity,
successes, phase lengths, policy versions) must be equal; float arrays agree to
``rtol=1e-5, atol=1e-6``: a batched matrix product rounds differently from a batch of one.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mtasp.learning.learner import MTASPLearner
from mtasp.learning.loop import _Actors, _play_episode, evaluate, run_algorithm1
from mtasp.learning.policy import Policy
from mtasp.learning.rollouts import StackedPolicies
from tests.learning.conftest import tiny_config
from tests.learning.toy import ToyTask

RTOL, ATOL = 1e-5, 1e-6
CASES = [
    ("toy-point", ["curriculum.n_teachers=3", "curriculum.goals_per_teacher=3",
                   "curriculum.train_intern=true"]),
    ("toy-map", ["curriculum.n_teachers=2", "curriculum.goals_per_teacher=2"]),
    ("toy-point", ["curriculum.mode=none", "curriculum.goals_per_teacher=5"]),
]


def _episode(config, task: ToyTask, lockstep: bool, episode: int = 0):
    """The rollouts of one episode and the learner that observed them (untrained policies)."""
    learner = MTASPLearner(task.spec, config, success_fn=task.is_success)
    lanes = [ToyTask(with_map=task.spec.occupancy_map is not None) for _ in range(9)] if lockstep else None
    actors = _Actors(learner, lanes)
    rollouts = []
    observe = learner.observe
    learner.observe = lambda rollout: (rollouts.append(rollout), observe(rollout))
    _play_episode(task, actors, config, episode, np.random.default_rng(episode), [])
    return rollouts, learner


def _assert_same_phase(mine, theirs, where: str) -> None:
    assert (mine is None) == (theirs is None), where
    if mine is None:
        return
    assert (mine.terminated, mine.truncated, mine.steps) == (
        theirs.terminated, theirs.truncated, theirs.steps), where
    np.testing.assert_array_equal(mine.policy_versions, theirs.policy_versions)
    for name in ("vectors", "achieved_goals", "actions", "desired_goal"):
        a, b = getattr(mine, name), getattr(theirs, name)
        if a is not None:
            np.testing.assert_allclose(a, b, rtol=RTOL, atol=ATOL, err_msg=f"{where} {name}")
    if mine.maps is not None:
        np.testing.assert_array_equal(mine.maps, theirs.maps)


@pytest.mark.parametrize(("task_name", "overrides"), CASES)
def test_lockstep_rollouts_equal_sequential_rollouts(task_name: str, overrides: list[str]) -> None:
    config = tiny_config(task_name, *overrides)
    task = ToyTask(with_map=task_name == "toy-map")
    sequential, single = _episode(config, task, lockstep=False)
    lockstep, stepped = _episode(config, task, lockstep=True)
    c = config.curriculum
    assert len(sequential) == len(lockstep) == c.n_teachers * c.goals_per_teacher
    for i, (a, b) in enumerate(zip(sequential, lockstep, strict=True)):
        assert (a.teacher_index, a.goal_valid, a.student_success, a.intern_success) == (
            b.teacher_index, b.goal_valid, b.student_success, b.intern_success), i
        np.testing.assert_allclose(a.goal, b.goal, rtol=RTOL, atol=ATOL)
        for role in ("teacher", "student", "intern"):
            _assert_same_phase(getattr(a, role), getattr(b, role), f"rollout {i} {role}")
    # the rewards and transitions derived from them
    assert single.counters == stepped.counters
    for name, agent in single.agents.items():
        mine, theirs = agent.buffer.contents(), stepped.agents[name].buffer.contents()
        for key, values in mine.items():
            np.testing.assert_allclose(values, theirs[key], rtol=RTOL, atol=ATOL, err_msg=f"{name} {key}")
    assert sum(r.goal_valid for r in sequential) > 0  # the learners' phases were exercised


def test_a_whole_lockstep_run_matches_the_sequential_run() -> None:
    config = tiny_config("toy-point", "curriculum.n_teachers=2", "curriculum.goals_per_teacher=3",
                         "curriculum.train_intern=true", "curriculum.episodes=3")
    rows = {}
    for lockstep in (False, True):
        result = run_algorithm1(dataclasses.replace(config, lockstep_rollouts=lockstep), task=ToyTask(),
                                task_factory=ToyTask)
        rows[lockstep] = result.rows
        counters = result.learner.counters
        assert counters["rollouts"] == 3 * 6
        rows[f"counters {lockstep}"] = dict(counters)
    assert rows["counters False"] == rows["counters True"]
    for a, b in zip(rows[False], rows[True], strict=True):
        assert a.keys() == b.keys()
        for key in a:
            if key != "wall_s":
                assert a[key] == pytest.approx(b[key], rel=1e-3, abs=1e-4), key


def test_stacked_teachers_act_as_each_teacher_alone() -> None:
    config = tiny_config("toy-map", "curriculum.n_teachers=3")
    task = ToyTask(with_map=True)
    learner = MTASPLearner(task.spec, config, success_fn=task.is_success)
    policies = []
    for k in range(3):
        policy = Policy(task.spec, "teacher", config.network)
        policy.load_bytes(learner.policy_bytes(f"teacher/{k}"))
        policies.append(policy)
    observations = []
    for seed in range(4):
        task.reset(seed)
        observations.append(task.observe())
    which = [2, 0, 2, 1]  # teacher 2 acts twice, teacher 1 once: rows are padded per teacher
    rngs = [np.random.default_rng(i) for i in range(4)]
    stacked = StackedPolicies(policies).act(observations, which, 0.3, rngs)
    alone = [policies[k].act(o, 0.3, np.random.default_rng(i))
             for i, (o, k) in enumerate(zip(observations, which, strict=True))]
    np.testing.assert_allclose(stacked, np.stack(alone), rtol=RTOL, atol=ATOL)
    clean = [policies[k].act(observations[0], 0.0, np.random.default_rng(0)) for k in range(3)]
    assert not np.allclose(clean[0], clean[2])  # the teachers differ, so the rows must be routed right


class _SeekRightHalf(Policy):
    """Drives straight at goals in the right half of the box, stands still for the others."""

    def act(self, obs, explore_sigma, rng):
        if obs.desired_goal[0] <= 0:
            return np.zeros(2, np.float32)
        return np.clip((obs.desired_goal - obs.achieved_goal) * 10, -1, 1).astype(np.float32)

    def act_batch(self, observations, explore_sigma, rngs):
        return np.stack([self.act(o, explore_sigma, r) for o, r in zip(observations, rngs, strict=True)])


def test_lockstep_evaluation_equals_sequential_evaluation() -> None:
    config = tiny_config("toy-point", "curriculum.student_steps=30")
    task = ToyTask()
    seek = _SeekRightHalf(task.spec, "student", config.network)
    seeds = np.arange(11)
    alone = [evaluate(task, seek, 1, 30, seeds[i:]) for i in range(11)]
    assert 0 < sum(alone) < 11  # some goals reached, some not: the rate says which
    for lanes in (1, 4, 11):
        lockstep = evaluate(task, seek, 11, 30, seeds, [ToyTask() for _ in range(lanes)])
        assert lockstep == pytest.approx(sum(alone) / 11)
