"""The PyBullet driving task: determinism, exact restores, car physics, map, goals, bad input."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pytest

from mtasp.tasks import InvalidActionError, StartState, make_task
from mtasp.tasks.driving import Layout
from mtasp.tasks.driving.geometry import points_in_boxes, rasterize_boxes

NAMES = ("driving-block", "driving-racetrack")


def rollout(task, state: StartState, actions: np.ndarray, goal=None) -> tuple[np.ndarray, np.ndarray]:
    """Vectors and maps of a rollout from ``state``."""
    task.restore(state)
    task.set_goal(goal)
    observations = [task.observe()] + [task.step(a) for a in actions]
    return (np.stack([o.vector for o in observations]), np.stack([o.occupancy_map for o in observations]))


def random_actions(seed: int, steps: int) -> np.ndarray:
    """Mostly full throttle, so the car hits walls and obstacles along the way."""
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(0.5, 1.0, steps), rng.uniform(-0.6, 0.6, steps)]).astype(np.float32)


@pytest.fixture(scope="module", params=NAMES)
def task(request):
    task = make_task(request.param, seed=0)
    yield task
    task.close()


@pytest.fixture(scope="module")
def open_task():
    """An empty block arena for measuring the car."""
    task = make_task("driving-block", n_obstacles=0, seed=0)
    yield task
    task.close()


def test_same_seed_same_rollout(task) -> None:
    other = make_task(task.spec.name, seed=0)
    try:
        state = task.reset(seed=11)
        assert other.reset(seed=11).data == state.data
        assert task.reset(seed=12).data != state.data
        actions = random_actions(0, 60)
        for a, b in zip(rollout(task, state, actions), rollout(other, state, actions), strict=True):
            np.testing.assert_array_equal(a, b)
    finally:
        other.close()


def test_restore_is_exact_in_process_and_in_a_fresh_task(task) -> None:
    state = task.reset(seed=3)
    actions = random_actions(1, 150)
    goal = task.sample_random_goal(np.random.default_rng(0))
    first = rollout(task, state, actions, goal)
    for seed in range(3):  # other episodes in between leave contacts and motor targets behind
        task.reset(seed=100 + seed)
        for a in random_actions(seed, 80):
            task.step(a)
    again = rollout(task, state, actions, goal)
    fresh = make_task(task.spec.name)
    try:
        replayed = rollout(fresh, StartState(task=state.task, data=bytes(state.data)), actions, goal)
    finally:
        fresh.close()
    for a, b, c in zip(first, again, replayed, strict=True):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
    assert np.ptp(first[0][:, :2], axis=0).max() > 2.0  # the car really drove


def test_reset_moves_every_obstacle_and_spawns_clear() -> None:
    task = make_task("driving-block", n_obstacles=8, obstacle_size=(2.5, 1.5), seed=1)
    try:
        previous = None
        for seed in range(12):
            layout = Layout.from_bytes(task.reset(seed=seed).data)
            for body, (x, y, yaw) in zip(task.obstacle_bodies, layout.obstacles, strict=True):
                position, orientation = pb.getBasePositionAndOrientation(body, physicsClientId=task.client)
                assert np.allclose(position[:2], (x, y))
                assert math.isclose(
                    pb.getEulerFromQuaternion(orientation)[2], math.remainder(yaw, 2 * math.pi), abs_tol=1e-9)
            if previous is not None:
                assert np.all(np.any(layout.obstacles != previous, axis=1))
            previous = layout.obstacles
            for body in task.obstacle_bodies + task.wall_bodies:  # the physics agrees the spawn is clear
                assert not pb.getClosestPoints(task.car.body, body, 0.05, physicsClientId=task.client)
    finally:
        task.close()


def test_racetrack_spawns_on_the_track(task) -> None:
    for seed in range(10):
        task.reset(seed=seed)
        assert task.goal_validity(task.achieved_goal()).valid


def at_pose(task, x: float, y: float, yaw: float) -> None:
    obstacles = Layout.from_bytes(task.reset(seed=0).data).obstacles
    task.restore(StartState(task.spec.name, Layout(obstacles=obstacles, car=(x, y, yaw)).to_bytes()))


def test_map_agrees_with_geometry(task) -> None:
    task.reset(seed=5)
    observation = task.observe()
    maps = observation.occupancy_map
    assert maps.shape == (3, 75, 75)
    assert maps.dtype == np.uint8
    x, y = task.spec.map_grid.cell_centres()
    centres = np.stack([x, y], axis=-1)
    obstacles = task.obstacle_boxes()
    for i, box in enumerate(obstacles):  # every obstacle's footprint is in channel 1
        covered = points_in_boxes(centres, box)[..., 0]
        assert covered.sum() > 0, f"obstacle {i}"
        assert np.all(maps[1][covered]), f"obstacle {i}"
    border = np.abs(centres).max(-1) > task.arena.interior + 0.2  # the border walls
    assert np.all(maps[1][border])
    free = task.arena.free(centres, obstacles) & (np.abs(centres).max(-1) < task.arena.interior - 0.4)
    near_box = points_in_boxes(centres, obstacles).any(-1)
    assert maps[1][free & ~near_box].mean() < 0.35  # drivable space is mostly clear
    assert not maps[2].any()  # no goal set: empty goal channel


def test_the_lean_observation_is_the_reference_one_bit_for_bit(task) -> None:
    """``observe`` draws the car with :func:`rasterize_box` from plain floats and clips the vector
    without ``np.clip``; along a rollout into walls it equals the plain forms exactly."""
    task.reset(seed=7)
    task.set_goal(np.array([2.0, -3.0], np.float32))
    bounds = task.spec.observation
    for action in random_actions(3, 150):
        observation = task.step(action)
        x, y, yaw, forward, lateral, yaw_rate, steer = task.car.state()
        raw = np.array([x, y, math.sin(yaw), math.cos(yaw), forward, lateral, yaw_rate, steer], np.float32)
        assert observation.vector.tobytes() == np.clip(raw, bounds.low, bounds.high).tobytes()
        car = rasterize_boxes(task.spec.map_grid, task.footprint())
        np.testing.assert_array_equal(observation.occupancy_map[0], car)
    assert task.car.state()[3] != 0.0  # the car moved


# Poses chosen so that no footprint edge falls on a cell boundary (0.32 m cells from -12 m).
@pytest.mark.parametrize("pose", [(0.05, -5.5, 0.0), (-8.03, 0.37, math.pi / 2), (0.23, 5.23, math.pi)])
def test_car_channel_at_known_poses(task, pose) -> None:
    at_pose(task, *pose)
    maps = task.observe().occupancy_map
    grid = task.spec.map_grid
    width = (grid.high[0] - grid.low[0]) / grid.size[1]
    x0 = grid.low[0] + np.arange(grid.size[1]) * width
    y1 = grid.high[1] - np.arange(grid.size[0]) * width
    half_l, half_w = task.car_params.length / 2, task.car_params.width / 2
    ex, ey = (half_l, half_w) if abs(math.sin(pose[2])) < 0.5 else (half_w, half_l)
    cols = (x0 + width > pose[0] - ex) & (x0 < pose[0] + ex)
    rows = (y1 > pose[1] - ey) & (y1 - width < pose[1] + ey)
    np.testing.assert_array_equal(maps[0], np.outer(rows, cols).astype(np.uint8))
    position, _ = pb.getBasePositionAndOrientation(task.car.body, physicsClientId=task.client)
    assert np.allclose(position[:2], pose[:2])
    vector = task.observe().vector
    expected = [pose[0], pose[1], math.sin(pose[2]), math.cos(pose[2])]
    np.testing.assert_allclose(vector[:4], expected, atol=1e-6)


def turning_radius(task, steering: float, steps: int = 120) -> float:
    at_pose(task, 0.0, 0.0, 0.0)
    points = np.array([task.step([0.4, steering]).vector[:2] for _ in range(steps)])[steps // 3:]
    design = np.column_stack([2 * points, np.ones(len(points))])
    cx, cy, c = np.linalg.lstsq(design, (points ** 2).sum(1), rcond=None)[0]
    return math.sqrt(c + cx * cx + cy * cy)


def test_full_steering_range_steers(open_task) -> None:
    r5, r6 = turning_radius(open_task, 0.5), turning_radius(open_task, 0.6)
    assert r6 < 0.9 * r5 < 1.5
    assert turning_radius(open_task, 0.3) > r5 * 1.3
    at_pose(open_task, 0.0, 0.0, 0.0)
    for _ in range(30):
        left = open_task.step([0.4, 0.6]).vector
    at_pose(open_task, 0.0, 0.0, 0.0)
    for _ in range(30):
        right = open_task.step([0.4, -0.6]).vector
    assert left[6] > 0.5
    assert right[6] < -0.5
    assert math.isclose(left[1], -right[1], rel_tol=0.05)


def test_throttle_sets_speed_without_bias(open_task) -> None:
    top = open_task.car_params.max_speed
    for throttle in (0.0, 0.25, 1.0):
        at_pose(open_task, -8.0, 0.0, 0.0)
        for _ in range(60):
            vector = open_task.step([throttle, 0.0]).vector
        assert math.isclose(vector[4], throttle * top, abs_tol=0.08 * top), throttle
    at_pose(open_task, 0.0, 0.0, 0.0)
    for _ in range(45):
        vector = open_task.step([0.0, 0.6]).vector
    assert np.abs(vector[:2]).max() < 0.01  # throttle 0 drives nowhere (turning the wheels shifts it by mm)
    # One control step lasts 1/30 s: at a steady 1 m/s the car covers 1/30 m per step.
    at_pose(open_task, -8.0, 0.0, 0.0)
    xs = [open_task.step([1.0 / top, 0.0]).vector[0] for _ in range(60)]
    assert math.isclose(xs[-1] - xs[-31], 1.0, rel_tol=0.05)


def test_bad_actions(task) -> None:
    state = task.reset(seed=2)
    for bad in ([np.nan, 0.0], [0.5, np.inf], [0.5], [[0.5, 0.0]]):
        with pytest.raises(InvalidActionError):
            task.step(np.array(bad, dtype=np.float32))
    # The simulator survived and is untouched: the rollout equals one that never saw bad input.
    clean = rollout(task, state, random_actions(2, 20))
    task.restore(state)
    with pytest.raises(InvalidActionError, match="NaN"):
        task.step([np.nan, np.nan])
    dirty = [task.observe().vector] + [task.step(a).vector for a in random_actions(2, 20)]
    np.testing.assert_array_equal(np.stack(dirty), clean[0])
    # Out-of-bounds actions are clipped to the bounds.
    clipped = rollout(task, state, np.tile([[3.0, 5.0]], (20, 1)))
    bounded = rollout(task, state, np.tile([[1.0, 0.6]], (20, 1)))
    np.testing.assert_array_equal(clipped[0], bounded[0])


def test_goals(task) -> None:
    task.reset(seed=4)
    goal = task.sample_random_goal(np.random.default_rng(1))
    task.set_goal(goal)
    observation = task.observe()
    np.testing.assert_array_equal(observation.occupancy_map[2], task.spec.map_grid.disk(goal))
    np.testing.assert_array_equal(observation.desired_goal, goal)
    task.set_goal(None)
    assert task.observe().desired_goal is None
    assert not task.observe().occupancy_map[2].any()
    with pytest.raises(ValueError, match="shape"):
        task.set_goal(np.zeros(3))
    with pytest.raises(ValueError, match="shape"):
        task.goal_validity(np.zeros((2, 2)))
    assert "outside the arena" in task.goal_validity(np.array([0.0, 30.0])).reason
    if len(task.obstacle_boxes()):
        assert "inside obstacle" in task.goal_validity(task.obstacle_boxes()[0, :2]).reason
    else:
        assert "off the track" in task.goal_validity(np.zeros(2)).reason
    rng = np.random.default_rng(2)
    assert all(task.goal_validity(task.sample_random_goal(rng)).valid for _ in range(100))


def test_reward_and_success_are_vectorised(task) -> None:
    radius = task.config.success_radius
    desired = np.zeros((4, 3, 2), dtype=np.float32)
    achieved = np.zeros_like(desired)
    achieved[..., 0] = np.linspace(0, 2 * radius, 12).reshape(4, 3)
    success = task.is_success(achieved, desired)
    assert success.shape == (4, 3)
    np.testing.assert_array_equal(success, achieved[..., 0] <= radius)
    np.testing.assert_array_equal(task.compute_reward(achieved, desired), np.where(success, 5.0, 0.0))
    assert task.compute_reward(np.array([radius * 0.99, 0]), np.zeros(2)) == 5.0
    assert task.compute_reward(np.array([radius * 1.01, 0]), np.zeros(2)) == 0.0


def test_tasks_coexist_in_one_process() -> None:
    a, b = make_task("driving-block"), make_task("driving-block")
    try:
        sa, sb = a.reset(seed=1), b.reset(seed=2)
        alone = rollout(a, sa, random_actions(3, 40))[0]
        a.restore(sa)
        b.restore(sb)
        interleaved = []
        for action, other in zip(random_actions(3, 40), random_actions(4, 40), strict=True):
            interleaved.append(a.step(action).vector)
            b.step(other)
        np.testing.assert_array_equal(np.stack(interleaved), alone[1:])
    finally:
        a.close()
        b.close()


def test_bad_start_states_and_names(task) -> None:
    with pytest.raises(ValueError, match="cannot restore"):
        task.restore(StartState(task="fetch-reach", data=b""))
    with pytest.raises(ValueError, match="not a driving layout"):
        task.restore(StartState(task=task.spec.name, data=b"0123456789abcdef"))
    with pytest.raises(ValueError, match="obstacles"):
        task.restore(StartState(task.spec.name, Layout(np.zeros((9, 3)), (0.0, 0.0, 0.0)).to_bytes()))
    with pytest.raises(ValueError, match="unknown task"):
        make_task("driving-moon")


def test_render(task) -> None:
    task.reset(seed=6)
    task.set_goal(task.sample_random_goal(np.random.default_rng(0)))
    image = task.render()
    assert image.shape == (300, 300, 3)
    assert image.dtype == np.uint8
    colours = {tuple(c) for c in image.reshape(-1, 3)}
    assert {(210, 40, 40), (60, 180, 75), (70, 70, 80)} <= colours  # car, goal, walls


@pytest.mark.parametrize("name", NAMES)
def test_a_task_without_maps_is_the_same_simulation_with_vector_observations(name: str) -> None:
    """``maps=False`` (for vector-only learners): no map in the spec or the observations, the same
    vectors bit for bit, and the map's geometry still known to the oracle and the renders."""
    drawn, bare = make_task(name, seed=0), make_task(name, seed=0, maps=False)
    try:
        assert bare.spec.occupancy_map is None
        assert bare.spec.map_grid is None
        assert bare.map_grid == drawn.spec.map_grid == drawn.map_grid
        assert (bare.spec.observation, bare.spec.goal, bare.spec.action) == (
            drawn.spec.observation, drawn.spec.goal, drawn.spec.action)
        state = drawn.reset(seed=5)
        goal = drawn.sample_random_goal(np.random.default_rng(0))
        actions = random_actions(1, 80)
        vectors, _ = rollout(drawn, state, actions, goal)
        bare.restore(state)
        bare.set_goal(goal)
        observations = [bare.observe()] + [bare.step(a) for a in actions]
        assert all(o.occupancy_map is None for o in observations)
        np.testing.assert_array_equal(np.stack([o.vector for o in observations]), vectors)
        np.testing.assert_array_equal(bare.render(64), drawn.render(64))
    finally:
        drawn.close()
        bare.close()


@pytest.mark.parametrize("name", NAMES)
def test_rigid_static_bodies_change_only_the_contacts(name: str) -> None:
    """``static_bodies="rigid"``: the car drives the same bit for bit while it touches nothing (after
    a contact, the last bits may differ: on the racetrack, a few seconds later), the walls still hold
    it, and its rollouts are as exactly repeatable as the default's."""
    default, rigid = make_task(name, seed=0), make_task(name, seed=0, static_bodies="rigid")
    fresh = make_task(name, static_bodies="rigid")
    try:
        state = default.reset(seed=7)
        actions = np.tile(np.float32([[1.0, 0.1]]), (300, 1))  # 10 s at full throttle: into the walls
        reference, _ = rollout(default, state, actions)
        vectors, _ = rollout(rigid, state, actions)
        same = np.all(vectors == reference, axis=1)
        assert same[:20].all()               # two thirds of a second of free driving
        assert np.abs(vectors[:, :2]).max() < rigid.arena.interior  # the walls held the car
        np.testing.assert_array_equal(rollout(rigid, state, actions)[0], vectors)
        np.testing.assert_array_equal(rollout(fresh, state, actions)[0], vectors)
    finally:
        for task in (default, rigid, fresh):
            task.close()


def test_static_bodies_must_be_known() -> None:
    with pytest.raises(ValueError, match="static_bodies must be one of multibody, rigid"):
        make_task("driving-block", static_bodies="soft")


def test_the_run_config_offers_exactly_the_tasks_static_bodies() -> None:
    # The task layer validates on its own (it does not import the config), so the two lists are
    # kept equal by hand; this is the check that they are.
    from typing import get_args, get_type_hints

    from mtasp.config.algorithm import SimulationConfig
    from mtasp.tasks.driving.spec import STATIC_BODIES

    assert get_args(get_type_hints(SimulationConfig)["static_bodies"]) == STATIC_BODIES
