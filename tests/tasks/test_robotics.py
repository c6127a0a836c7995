"""FetchReach and FetchPush behind the goal-task interface (mtasp.tasks.robotics)."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("gymnasium_robotics")

from mtasp.tasks import InvalidActionError, StartState, make_task, task_spec
from mtasp.tasks.robotics import SNAPSHOT_VERSION, GymRoboticsTask, SnapshotError

TASKS = ("fetch-reach", "fetch-push")


@pytest.fixture(scope="module", params=TASKS)
def task(request: pytest.FixtureRequest) -> GymRoboticsTask:
    built = make_task(request.param, seed=0)
    yield built
    built.close()


@pytest.fixture(scope="module")
def fresh_tasks() -> dict[str, GymRoboticsTask]:
    """Second instances, built with another seed, standing in for another process."""
    built = {name: make_task(name, seed=123) for name in TASKS}
    yield built
    for each in built.values():
        each.close()


def actions(seed: int, steps: int = 40) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.0, 1.0, size=(steps, 4)).astype(np.float32)


def rollout(task: GymRoboticsTask, start: StartState, moves: np.ndarray) -> dict[str, np.ndarray]:
    """Restore ``start`` and play ``moves``; everything observed, plus the final snapshot."""
    task.restore(start)
    observations = [task.observe()] + [task.step(move) for move in moves]
    return {
        "vectors": np.stack([obs.vector for obs in observations]),
        "achieved": np.stack([obs.achieved_goal for obs in observations]),
        "final": np.frombuffer(task.snapshot().data, np.uint8),
    }


def assert_same_rollout(first: dict[str, np.ndarray], second: dict[str, np.ndarray]) -> None:
    for key in first:
        np.testing.assert_array_equal(first[key], second[key], err_msg=key)


# --- the lean step and observation ---------------------------------------------------

def test_the_observer_and_the_lean_step_are_the_librarys_bit_for_bit(task: GymRoboticsTask) -> None:
    """FetchObserver against env._get_obs(), and task.step against env.step, on one trajectory."""
    start, moves = task.reset(seed=21), actions(21, steps=60)
    ours = rollout(task, start, moves)
    task.restore(start)
    env = task.env
    theirs = [env._get_obs()] + [env.step(move)[0] for move in moves]
    for mine, key in (("vectors", "observation"), ("achieved", "achieved_goal")):
        library = np.stack([o[key] for o in theirs]).astype(np.float32)
        np.testing.assert_array_equal(ours[mine], library, err_msg=key)
    task.restore(start)
    for move in moves:
        task.step(move)
        raw, library = task._observer(), env._get_obs()   # float64, before the task's float32 cast
        for key in ("observation", "achieved_goal", "desired_goal"):
            assert raw[key].dtype == library[key].dtype
            np.testing.assert_array_equal(raw[key], library[key], err_msg=key)


# --- specs ---------------------------------------------------------------------------

def test_spec_matches_live_env(task: GymRoboticsTask) -> None:
    spec, env = task_spec(task.name), task.env
    assert spec.name == task.spec.name == task.name
    assert spec.observation.shape == env.observation_space["observation"].shape
    assert spec.goal.shape == env.observation_space["achieved_goal"].shape
    assert spec.action.shape == env.action_space.shape
    np.testing.assert_array_equal(spec.action.low, env.action_space.low)
    np.testing.assert_array_equal(spec.action.high, env.action_space.high)
    live_low, live_high = task.goal_box
    np.testing.assert_allclose(spec.goal.low, live_low, atol=1e-6)
    np.testing.assert_allclose(spec.goal.high, live_high, atol=1e-6)
    assert spec.occupancy_map is None
    assert spec.success_reward == 1.0


def test_spec_needs_no_simulator() -> None:
    code = ("import sys; from mtasp.tasks import task_spec; task_spec('fetch-reach'); "
            "task_spec('fetch-push'); "
            "assert 'mujoco' not in sys.modules and 'gymnasium_robotics' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_unknown_task_name_lists_the_known_ones() -> None:
    with pytest.raises(ValueError, match=r"unknown task 'fetch-reachh'.*fetch-push.*fetch-reach"):
        make_task("fetch-reachh")


def test_env_has_no_time_limit(task: GymRoboticsTask) -> None:
    import gymnasium as gym

    assert not isinstance(task.env, gym.Wrapper)


# --- start states and exact replay ---------------------------------------------------

def test_reset_is_deterministic_from_a_seed(task: GymRoboticsTask,
                                            fresh_tasks: dict[str, GymRoboticsTask]) -> None:
    other = fresh_tasks[task.name]
    assert task.reset(seed=11) == other.reset(seed=11)
    first = task.observe()
    assert first.desired_goal is not None
    assert task.is_valid_goal(first.desired_goal)
    assert task.reset(seed=12).data != task.reset(seed=11).data


def test_two_rollouts_from_one_start_are_bitwise_identical(task: GymRoboticsTask) -> None:
    start, moves = task.reset(seed=3), actions(3)
    straight_after_reset = rollout(task, start, moves)
    task.reset(seed=99)                   # wander off to another world in between
    assert_same_rollout(straight_after_reset, rollout(task, start, moves))


def test_restore_in_a_fresh_instance_is_bitwise_identical(
        task: GymRoboticsTask, fresh_tasks: dict[str, GymRoboticsTask]) -> None:
    start, moves = task.reset(seed=4), actions(4)
    other = fresh_tasks[task.name]
    other.reset(seed=77)
    copied = StartState(start.task, bytes(start.data))   # as if read back from disk
    assert_same_rollout(rollout(task, start, moves), rollout(other, copied, moves))
    np.testing.assert_array_equal(other.observe().desired_goal, task.observe().desired_goal)


def test_restore_brings_back_the_start_goal(task: GymRoboticsTask) -> None:
    start = task.reset(seed=5)
    goal = task.observe().desired_goal
    task.set_goal(None)
    assert task.observe().desired_goal is None
    task.restore(start)
    np.testing.assert_array_equal(task.observe().desired_goal, goal)
    task.set_goal(None)
    assert task.snapshot() != start       # the goal is part of the snapshot


def test_snapshot_from_another_task_is_rejected(
        fresh_tasks: dict[str, GymRoboticsTask]) -> None:
    reach, push = fresh_tasks["fetch-reach"], fresh_tasks["fetch-push"]
    push_start = push.reset(seed=1)
    with pytest.raises(SnapshotError, match=r"'fetch-push'.*'fetch-reach'"):
        reach.restore(push_start)
    # Relabelled start states are caught by the header, not only by StartState.task.
    with pytest.raises(SnapshotError, match="snapshot of task 'fetch-push'"):
        reach.restore(dataclasses.replace(push_start, task="fetch-reach"))


@pytest.mark.parametrize(("corrupt", "message"), [
    (lambda data: b"XXXX" + data[4:], "bad magic"),
    (lambda data: data[:4] + (SNAPSHOT_VERSION + 1).to_bytes(2, "little") + data[6:], "version"),
    (lambda data: data[:-4], "bytes"),
])
def test_corrupt_snapshot_is_rejected(fresh_tasks: dict[str, GymRoboticsTask], corrupt,
                                      message: str) -> None:
    reach = fresh_tasks["fetch-reach"]
    start = reach.reset(seed=2)
    with pytest.raises(SnapshotError, match=message):
        reach.restore(StartState(start.task, corrupt(start.data)))


# --- actions -------------------------------------------------------------------------

def test_out_of_bounds_actions_are_clipped(task: GymRoboticsTask) -> None:
    start, moves = task.reset(seed=6), actions(6, steps=10)
    clipped = rollout(task, start, np.clip(moves * 3.0, -1.0, 1.0))
    assert_same_rollout(clipped, rollout(task, start, moves * 3.0))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises_and_leaves_the_simulator_usable(
        task: GymRoboticsTask, bad: float) -> None:
    start, moves = task.reset(seed=7), actions(7, steps=6)
    reference = rollout(task, start, moves)
    task.restore(start)
    for index, move in enumerate(moves):
        if index == 3:
            before = task.snapshot()
            with pytest.raises(InvalidActionError, match="NaN or inf"):
                task.step(np.array([0.1, bad, 0.0, 0.0]))
            assert task.snapshot() == before
        task.step(move)
    np.testing.assert_array_equal(np.frombuffer(task.snapshot().data, np.uint8),
                                  reference["final"])


def test_wrong_action_shape_raises(task: GymRoboticsTask) -> None:
    with pytest.raises(InvalidActionError, match=r"shape \(3,\), expected \(4,\)"):
        task.step(np.zeros(3))


def test_reach_achieved_goal_is_the_gripper(fresh_tasks: dict[str, GymRoboticsTask]) -> None:
    task = fresh_tasks["fetch-reach"]
    task.reset(seed=8)
    start = task.achieved_goal()
    np.testing.assert_array_equal(start, task.env.data.site("robot0:grip").xpos.astype(np.float32))
    for _ in range(5):
        task.step(np.array([1.0, 0.0, 0.0, 0.0]))
    assert task.achieved_goal()[0] > start[0] + 0.1    # up to 5 cm per step along +x


def test_push_achieved_goal_is_the_block(fresh_tasks: dict[str, GymRoboticsTask]) -> None:
    push = fresh_tasks["fetch-push"]
    push.reset(seed=8)
    block = push.achieved_goal()
    np.testing.assert_array_equal(block, push.env.data.site("object0").xpos.astype(np.float32))
    for _ in range(5):                                  # lift the gripper away from the block
        push.step(np.array([0.0, 0.0, 1.0, 0.0]))
    np.testing.assert_allclose(push.achieved_goal(), block, atol=1e-3)
    assert not np.allclose(push.observe().vector[:3], push.observe().achieved_goal, atol=0.05)


# --- goals ---------------------------------------------------------------------------

def test_set_goal_and_clear_it(task: GymRoboticsTask) -> None:
    task.reset(seed=9)
    goal = task.sample_random_goal(np.random.default_rng(9))
    task.set_goal(goal)
    np.testing.assert_array_equal(task.observe().desired_goal, goal)
    task.set_goal(None)
    assert task.observe().desired_goal is None


@pytest.mark.parametrize(("goal", "message"), [
    (np.zeros(2), "shape (2,), expected (3,)"),
    (np.array([1.3, np.nan, 0.5]), "NaN or inf"),
])
def test_malformed_goal_raises_and_is_invalid(task: GymRoboticsTask, goal: np.ndarray,
                                              message: str) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        task.set_goal(goal)
    validity = task.goal_validity(goal)
    assert not validity
    assert message in validity.reason


def test_goal_validity_follows_the_target_box(task: GymRoboticsTask) -> None:
    env = task.env
    centre = env.initial_gripper_xpos[:3] + env.target_offset
    if env.has_object:
        centre[2] = env.height_offset
    assert task.goal_validity(centre)
    beyond = env.target_range + 0.02
    for axis in range(3 if not env.has_object else 2):
        for sign in (-1.0, 1.0):
            goal = centre.copy()
            goal[axis] += sign * beyond
            validity = task.goal_validity(goal)
            assert not validity
            assert f"{'xyz'[axis]}=" in validity.reason
            goal[axis] -= sign * 0.04                  # back inside the box
            assert task.goal_validity(goal)


def test_push_goal_must_lie_on_the_table(fresh_tasks: dict[str, GymRoboticsTask]) -> None:
    push = fresh_tasks["fetch-push"]
    on_table = push.sample_random_goal(np.random.default_rng(0))
    for dz in (-0.05, 0.05):                           # below the table top / in the air
        validity = push.goal_validity(on_table + np.array([0.0, 0.0, dz]))
        assert not validity
        assert "z=" in validity.reason


def test_random_goals_are_seeded_valid_and_cover_the_box(task: GymRoboticsTask) -> None:
    goals = np.stack([task.sample_random_goal(np.random.default_rng(10)) for _ in range(2)])
    np.testing.assert_array_equal(goals[0], goals[1])
    rng = np.random.default_rng(11)
    many = np.stack([task.sample_random_goal(rng) for _ in range(1000)])
    assert all(task.is_valid_goal(goal) for goal in many)
    assert task.coverage_grid.coverage(many) > 0.95
    if task.env.has_object:
        np.testing.assert_allclose(many[:, 2], task.env.height_offset, atol=1e-6)


def test_goal_sampling_leaves_the_env_stream_alone(task: GymRoboticsTask) -> None:
    task.reset(seed=12)
    expected = task.reset()
    task.reset(seed=12)
    task.sample_random_goal(np.random.default_rng(0))
    assert task.reset() == expected


def test_sample_random_goal_needs_a_generator(task: GymRoboticsTask) -> None:
    with pytest.raises(TypeError, match=r"numpy\.random\.Generator"):
        task.sample_random_goal(0)


def test_coverage_grid(task: GymRoboticsTask) -> None:
    expected = (5, 5, 5) if task.name == "fetch-reach" else (5, 5, 1)
    assert task.coverage_grid.bins == expected
    low, high = task.goal_box
    np.testing.assert_array_equal(task.coverage_grid.low, low)
    np.testing.assert_array_equal(task.coverage_grid.high, high)


# --- success and reward --------------------------------------------------------------

def test_success_and_reward_match_the_env_in_batches(task: GymRoboticsTask) -> None:
    rng = np.random.default_rng(13)
    desired = rng.uniform(1.0, 1.5, size=(4, 64, 3))
    # distances spread around the threshold so both outcomes occur
    direction = rng.normal(size=desired.shape)
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    achieved = desired + direction * rng.uniform(0.0, 0.1, size=(4, 64, 1))
    success = task.is_success(achieved, desired)
    assert success.shape == (4, 64)
    assert success.dtype == bool
    assert 0 < success.mean() < 1
    np.testing.assert_array_equal(success, task.env._is_success(achieved, desired).astype(bool))
    reward = task.compute_reward(achieved, desired)
    assert reward.dtype == np.float32
    np.testing.assert_array_equal(reward - 1.0, task.env.compute_reward(achieved, desired, None))


def test_success_broadcasts_one_goal_over_a_batch(task: GymRoboticsTask) -> None:
    goal = np.array([1.3, 0.75, 0.5])
    achieved = goal + np.array([[0.0, 0.0, 0.0], [0.049, 0.0, 0.0], [0.051, 0.0, 0.0]])
    np.testing.assert_array_equal(task.is_success(achieved, goal), [True, True, False])
    with pytest.raises(ValueError, match="desired_goal has shape"):
        task.is_success(achieved, goal[:2])


def test_student_succeeds_on_the_teachers_end_state(task: GymRoboticsTask) -> None:
    start = task.reset(seed=14)
    task.set_goal(None)
    for move in actions(14, steps=20):
        task.step(move)
    teacher_goal = task.achieved_goal()
    task.restore(start)
    task.set_goal(teacher_goal)
    for move in actions(14, steps=20):                 # the teacher's own actions replayed
        task.step(move)
    assert task.is_success(task.achieved_goal(), task.observe().desired_goal)
    np.testing.assert_array_equal(task.achieved_goal(), teacher_goal)
