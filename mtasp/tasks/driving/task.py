"""DrivingTask: the PyBullet driving simulator as a :class:`~mtasp.tasks.base.GoalTask`.

One task owns one PyBullet DIRECT client, so any number of tasks coexist in a process (the
environment service runs many trials side by side). Each control step lasts ``control_dt``
(1/30 s) and is integrated in ``substeps`` physics steps.

Observation vector (``float32[8]``, see :data:`OBSERVATION_LAYOUT`): x, y (m, world frame),
sin(yaw), cos(yaw), forward and lateral speed (m/s, car frame), yaw rate (rad/s), steering
angle (rad), clipped to ``spec.observation``'s bounds. The goal is the car's (x, y). The
occupancy map is ``uint8[3, 75, 75]`` in the world frame over the arena and its walls:
channel 0 the car's footprint, 1 every wall and obstacle, 2 the goal disk
(``map_grid.disk(goal)``; empty when no goal is set). It is drawn from the known
geometry, no camera.

Start states: :meth:`reset` draws a layout (obstacles and a collision-free spawn, car at rest)
and returns its bytes. :meth:`restore` moves the bodies back (tens of microseconds, nothing is
rebuilt), in this task or in a fresh one (another process): two rollouts from one start state
with the same actions are bitwise identical (see ``docs/driving.md``).
"""

from __future__ import annotations

import contextlib
import math
import weakref
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from mtasp.seeding import generator
from mtasp.tasks.base import (
    CoverageGrid,
    GoalTask,
    GoalValidity,
    StartState,
    TaskObservation,
    check_action,
    check_goal,
)
from mtasp.tasks.driving.arena import Arena, Layout
from mtasp.tasks.driving.car import CarParams
from mtasp.tasks.driving.car_body import Car
from mtasp.tasks.driving.geometry import rasterize_box, rasterize_boxes
from mtasp.tasks.driving.spec import MAP_CHANNELS, DrivingConfig, driving_map_grid, driving_spec

WALL_HEIGHT = 0.5
LAYOUT_ATTEMPTS = 100
WALL_RGBA = (0.3, 0.3, 0.35, 1.0)
OBSTACLE_RGBA = (0.6, 0.4, 0.25, 1.0)


def _quaternion(yaw: float) -> list[float]:
    return [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]


@dataclass
class _LayoutCache:
    """What a seen layout costs to recompute: its parsed form and its static map channel."""

    layout: Layout
    obstacle_boxes: np.ndarray
    obstacle_channel: np.ndarray


class DrivingTask(GoalTask):
    """A car in an :class:`~mtasp.tasks.driving.arena.Arena`, driven by (throttle, steering).

    Actions are ``[throttle, steering]``; values out of ``spec.action``'s bounds are clipped,
    and NaN or inf raise :class:`~mtasp.tasks.base.InvalidActionError` before the simulator is
    touched. The reward is ``spec.success_reward`` (+5) within ``success_radius`` of the goal.
    """

    def __init__(self, name: str, arena: Arena, *, seed: int | None = None,
                 config: DrivingConfig | None = None, car: CarParams | None = None) -> None:
        config, car = config or DrivingConfig(), car or CarParams()
        self.arena, self.config, self.car_params = arena, config, car
        self.spec = driving_spec(name, arena, config, car)
        low, high = self.spec.observation.low, self.spec.observation.high
        if low is None or high is None:
            raise ValueError(f"task '{name}': the driving observation must be bounded")
        self._vector_bounds = (low, high)
        # The map's geometry, whether or not observations carry the map (DrivingConfig.maps).
        self.map_grid = driving_map_grid(arena, config)
        self.coverage_grid = CoverageGrid(low=np.full(2, -arena.interior), high=np.full(2, arena.interior),
                                          bins=(config.coverage_bins, config.coverage_bins))
        self._rng = np.random.default_rng(seed)
        self._client = pb.connect(pb.DIRECT)
        self._finalizer = weakref.finalize(self, _disconnect, self._client)
        self._build_world()
        self._static_channel = rasterize_boxes(self.map_grid, arena.static_boxes)
        self._cache: OrderedDict[bytes, _LayoutCache] = OrderedDict()
        self._goal: np.ndarray | None = None
        self._goal_channel = np.zeros(self.map_grid.size, dtype=np.uint8)
        self._layout: _LayoutCache | None = None

    # -- world ---------------------------------------------------------------------------------
    @property
    def _rigid(self) -> bool:
        # Static rigid bodies leave the multibody solver (DrivingConfig.static_bodies).
        return self.config.static_bodies == "rigid"

    def _build_world(self) -> None:
        c, cfg = self._client, self.config
        pb.setGravity(0, 0, -9.81, physicsClientId=c)
        # Sorted overlapping pairs make the solver's constraint order a function of the current
        # geometry rather than of the broadphase's history (defensive: cross-task restores
        # must not depend on what a task simulated before).
        pb.setPhysicsEngineParameter(fixedTimeStep=cfg.control_dt, numSubSteps=cfg.substeps,
                                     numSolverIterations=cfg.solver_iterations,
                                     deterministicOverlappingPairs=1, physicsClientId=c)
        plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
        self.ground_body = pb.createMultiBody(0, plane, useMaximalCoordinates=self._rigid, physicsClientId=c)
        self.wall_bodies = [self._static_box(box) for box in self.arena.static_boxes]
        # Obstacles are fixed bodies moved at each reset: one shape, parked outside until then.
        half = [*self.arena.obstacle_half, WALL_HEIGHT / 2]
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
        visual = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=OBSTACLE_RGBA,
                                      physicsClientId=c)
        self.obstacle_bodies = [
            pb.createMultiBody(0, shape, visual, basePosition=[100.0 + 5 * i, 100.0, WALL_HEIGHT / 2],
                               useMaximalCoordinates=self._rigid, physicsClientId=c)
            for i in range(self.arena.n_obstacles)]
        self.car = Car(c, self.car_params)

    def _static_box(self, box: np.ndarray) -> int:
        cx, cy, hx, hy, yaw = (float(v) for v in box)
        half = [hx, hy, WALL_HEIGHT / 2]
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=self._client)
        # Visual shapes only matter to PyBullet's GUI and cameras; the map never uses them.
        visual = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=WALL_RGBA,
                                      physicsClientId=self._client)
        return pb.createMultiBody(0, shape, visual, basePosition=[cx, cy, WALL_HEIGHT / 2],
                                  baseOrientation=_quaternion(yaw), useMaximalCoordinates=self._rigid,
                                  physicsClientId=self._client)

    def _sample_layout(self, seed: int) -> Layout:
        # Separate streams (mtasp.seeding): the obstacles never depend on how many spawn
        # candidates a layout needed, and nothing else in a run replays either stream.
        layout_rng, spawn_rng = generator(seed, "layout"), generator(seed, "spawn")
        for _ in range(LAYOUT_ATTEMPTS):
            obstacles = self.arena.sample_obstacles(layout_rng)
            boxes = self.arena.obstacle_boxes(obstacles)
            spawn = self.arena.sample_spawn(spawn_rng, boxes, self.car_params.half_extents())
            if spawn is not None:
                return Layout(obstacles=obstacles, car=spawn)
        raise RuntimeError(f"no collision-free spawn in {LAYOUT_ATTEMPTS} obstacle layouts: "
                           f"{self.arena.n_obstacles} obstacles of {self.arena.obstacle_size} m are too many")

    def _layout_entry(self, state: StartState) -> _LayoutCache:
        entry = self._cache.get(state.data)
        if entry is not None:
            self._cache.move_to_end(state.data)
            return entry
        layout = Layout.from_bytes(state.data)
        if len(layout.obstacles) != len(self.obstacle_bodies):
            raise ValueError(f"start state has {len(layout.obstacles)} obstacles, this task has "
                             f"{len(self.obstacle_bodies)}")
        boxes = self.arena.obstacle_boxes(layout.obstacles)
        channel = rasterize_boxes(self.map_grid, boxes, self._static_channel.copy())
        entry = self._cache[state.data] = _LayoutCache(layout, boxes, channel)
        if len(self._cache) > self.config.state_cache:
            self._cache.popitem(last=False)
        return entry

    def _apply_layout(self, layout: Layout) -> None:
        c = self._client
        for body, (x, y, yaw) in zip(self.obstacle_bodies, layout.obstacles, strict=True):
            pb.resetBasePositionAndOrientation(body, [x, y, WALL_HEIGHT / 2], _quaternion(yaw),
                                               physicsClientId=c)
        self.car.place(*layout.car)  # at rest, every joint straight, motor targets zero
        # Refresh the contact manifolds for the new poses, so that no contact of the previous
        # episode survives into this one (defensive, same reason as sorted pairs).
        pb.performCollisionDetection(physicsClientId=c)

    # -- GoalTask ------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> StartState:
        """Draw a new layout (from ``seed``, or from the task's own seeded generator) and start it.

        ``seed`` roots the layout's ``layout`` (obstacles) and ``spawn`` (car pose) streams.
        """
        if seed is None:
            seed = int(self._rng.integers(2**31))
        state = StartState(task=self.spec.name, data=self._sample_layout(int(seed)).to_bytes())
        self.restore(state)
        return state

    def restore(self, state: StartState) -> None:
        """Put the world back into ``state`` exactly (obstacles, car, motors); clears the goal.

        Bodies are moved, not rebuilt. ``saveState``/``restoreState`` is not used: a snapshot
        costs about 2 ms to save (once per reset) against tens of microseconds to move the
        bodies, and moving them is already bitwise exact, in this task or a fresh one.
        """
        if not isinstance(state, StartState) or state.task != self.spec.name:
            raise ValueError(f"cannot restore {state!r} into task '{self.spec.name}'")
        entry = self._layout_entry(state)
        self._apply_layout(entry.layout)
        self._layout = entry
        self.set_goal(None)
        self._state = self.car.state()

    def set_goal(self, goal: np.ndarray | None) -> None:
        if goal is None:
            self._goal = None
            self._goal_channel = np.zeros(self.map_grid.size, dtype=np.uint8)
        else:
            self._goal = check_goal(goal, self.spec.goal)
            if self.config.maps:
                self._goal_channel = self.map_grid.disk(self._goal)

    def step(self, action: np.ndarray) -> TaskObservation:
        throttle, steering = check_action(action, self.spec.action)
        self._require_layout()
        self.car.apply(throttle, steering)
        pb.stepSimulation(physicsClientId=self._client)
        self._state = self.car.state()
        return self.observe()

    def observe(self) -> TaskObservation:
        layout = self._require_layout()
        x, y, yaw, forward, lateral, yaw_rate, steer = self._state.tolist()  # plain floats are faster
        vector = np.array([x, y, math.sin(yaw), math.cos(yaw), forward, lateral, yaw_rate, steer],
                          dtype=np.float32)
        low, high = self._vector_bounds
        np.minimum(np.maximum(vector, low, out=vector), high, out=vector)  # np.clip's result, faster
        return TaskObservation(vector=vector, achieved_goal=vector[:2].copy(),
                               desired_goal=None if self._goal is None else self._goal.copy(),
                               occupancy_map=self._draw_map(layout) if self.config.maps else None)

    def _draw_map(self, layout: _LayoutCache) -> np.ndarray:
        maps = np.empty((len(MAP_CHANNELS), *self.map_grid.size), dtype=np.uint8)
        maps[0] = 0
        rasterize_box(self.map_grid, maps[0], *self._car_box())  # the car, as rasterize_boxes(footprint())
        maps[1] = layout.obstacle_channel
        maps[2] = self._goal_channel
        return maps

    def achieved_goal(self) -> np.ndarray:
        return np.asarray(self._state[:2], dtype=np.float32)

    def goal_validity(self, goal: np.ndarray) -> GoalValidity:
        goal = check_goal(goal, self.spec.goal)
        reason = self.arena.invalid_reason(goal, self.obstacle_boxes())
        return GoalValidity(valid=not reason, reason=reason)

    def sample_random_goal(self, rng: np.random.Generator) -> np.ndarray:
        """A goal uniform over the current layout's free space."""
        return self.arena.sample_free_point(rng, self.obstacle_boxes()).astype(np.float32)

    def is_success(self, achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
        achieved = np.asarray(achieved_goal, dtype=np.float64)
        desired = np.asarray(desired_goal, dtype=np.float64)
        if achieved.shape[-1:] != (2,) or desired.shape[-1:] != (2,):
            raise ValueError(f"goals must be [..., 2], got {achieved.shape} and {desired.shape}")
        gap = achieved - desired  # the Euclidean norm as np.linalg.norm computes it, without its checks
        return np.sqrt(np.add.reduce(gap * gap, axis=-1)) <= self.config.success_radius

    def render(self, size: int = 300) -> np.ndarray:
        from mtasp.tasks.driving.render import render_top_down

        return render_top_down(self, size)

    def close(self) -> None:
        self._finalizer()

    # -- geometry of the current state ---------------------------------------------------------
    def footprint(self) -> np.ndarray:
        """The car's oriented rectangle, ``float64[1, 5]``."""
        return np.array([self._car_box()])

    def _car_box(self) -> tuple[float, float, float, float, float]:
        """The car's rectangle (cx, cy, half length, half width, yaw) in plain floats."""
        half_l, half_w = self.car_params.half_extents()
        x, y, yaw = self._state[:3].tolist()
        return x, y, half_l, half_w, yaw

    def obstacle_boxes(self) -> np.ndarray:
        """The current layout's movable obstacles, ``float64[n, 5]`` (walls: ``arena.static_boxes``)."""
        return self._require_layout().obstacle_boxes

    @property
    def client(self) -> int:
        """The PyBullet client id (for tests and benchmarks that inspect the simulator)."""
        return self._client

    def _require_layout(self) -> _LayoutCache:
        if self._layout is None:
            raise RuntimeError("call reset() or restore() before stepping or observing the task")
        return self._layout


def _disconnect(client: int) -> None:
    with contextlib.suppress(pb.error):  # already gone (e.g. at interpreter shutdown)
        pb.disconnect(physicsClientId=client)
