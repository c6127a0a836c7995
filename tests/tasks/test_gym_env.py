"""The Gymnasium GoalEnv wrapper and the registered MTASP/* ids."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mtasp.tasks  # noqa: F401 - registers the ids
from mtasp.tasks import InvalidActionError, make_task
from mtasp.tasks.gym_env import GYM_IDS, GoalTaskEnv

IDS = tuple(GYM_IDS)


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_passes_without_warnings(env_id) -> None:
    env = gym.make(env_id, horizon=30, render_mode="rgb_array")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(env.unwrapped, skip_render_check=False)
    finally:
        env.close()


@pytest.fixture(scope="module")
def env():
    env = gym.make("MTASP/DrivingBlock-v0", horizon=40).unwrapped
    yield env
    env.close()


def test_observation_keys_and_random_valid_goal(env) -> None:
    observation, _info = env.reset(seed=0)
    assert set(observation) == {"observation", "achieved_goal", "desired_goal", "occupancy_map"}
    assert observation["occupancy_map"].shape == (3, 75, 75)
    assert env.observation_space.contains(observation)
    assert env.task.goal_validity(observation["desired_goal"]).valid
    np.testing.assert_array_equal(observation["occupancy_map"][2],
                                  env.task.spec.map_grid.disk(observation["desired_goal"]))
    goals = {tuple(env.reset(seed=s)[0]["desired_goal"]) for s in range(5)}
    assert len(goals) == 5
    again, _ = env.reset(seed=0)
    for key in observation:
        np.testing.assert_array_equal(observation[key], again[key])


def test_step_reward_matches_compute_reward_and_truncates_at_horizon(env) -> None:
    observation, _ = env.reset(seed=1)
    far = env.task.achieved_goal()
    rng = np.random.default_rng(0)
    while np.linalg.norm(far - env.task.achieved_goal()) < 8.0:  # a goal the car cannot reach in 40 steps
        far = env.task.sample_random_goal(rng)
    s0 = env.start_state
    observation, _ = env.reset(options={"start_state": s0, "goal": far})
    rewards, truncations = [], []
    for t in range(40):
        observation, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert reward == env.compute_reward(observation["achieved_goal"], observation["desired_goal"], info)
        assert not terminated
        assert info["steps"] == t + 1
        rewards.append(reward)
        truncations.append(truncated)
    assert truncations == [False] * 39 + [True]
    assert set(rewards) == {0.0}
    # Vectorised: a batch of relabelled goals.
    achieved = np.stack([observation["achieved_goal"]] * 3)
    desired = achieved + np.float32([[0.0, 0.0], [0.5, 0.0], [3.0, 0.0]])
    np.testing.assert_array_equal(env.compute_reward(achieved, desired, None), [5.0, 5.0, 0.0])
    np.testing.assert_array_equal(env.compute_terminated(achieved, desired, None), [True, True, False])
    np.testing.assert_array_equal(env.compute_truncated(achieved, desired, {"steps": 40}), [True] * 3)


def test_terminates_on_success_with_reward_five(env) -> None:
    env.reset(seed=2)
    near = env.task.achieved_goal() + np.float32([0.3, 0.0])
    env.reset(options={"start_state": env.start_state, "goal": near})
    _, reward, terminated, truncated, info = env.step(np.float32([0.0, 0.0]))
    assert (reward, terminated, truncated, info["is_success"]) == (5.0, True, False, True)


def test_replay_with_options_is_exact(env) -> None:
    env.reset(seed=3)
    s0, goal = env.start_state, env.unwrapped._goal
    actions = np.random.default_rng(1).uniform(env.action_space.low, env.action_space.high, (30, 2))
    runs = []
    for _ in range(2):
        env.reset(options={"start_state": s0, "goal": goal})
        runs.append(np.stack([env.step(a)[0]["observation"] for a in actions]))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_bad_input(env) -> None:
    env.reset(seed=4)
    with pytest.raises(InvalidActionError, match="NaN"):
        env.step(np.float32([np.nan, 0.0]))
    env.step(np.float32([0.5, 0.0]))  # still works
    with pytest.raises(ValueError, match="horizon"):
        GoalTaskEnv("driving-block", horizon=0)
    with pytest.raises(ValueError, match="unknown task"):
        GoalTaskEnv("driving-mars")
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"goals": None})
    with pytest.raises(ValueError, match="render_mode"):
        GoalTaskEnv(make_task("driving-block"), render_mode="human")
