"""A tiny point-mass goal task (vector-only, or with a small occupancy map) for fast tests.

A point moves in the box [-1, 1]^2 by 0.1 * action per step; a goal is reached within 0.1.
Goals outside [-0.9, 0.9]^2 are invalid, so a wandering teacher does set invalid goals.
With ``with_map``, the observation carries a 3x15x15 map (car disk, a fixed obstacle
cross, goal disk) drawn with :class:`MapGrid`, exactly as the driving tasks draw theirs.
"""

from __future__ import annotations

import numpy as np

from mtasp.tasks.base import (
    ArraySpec,
    CoverageGrid,
    GoalTask,
    GoalValidity,
    MapGrid,
    StartState,
    TaskObservation,
    TaskSpec,
    check_action,
)

GRID = MapGrid(low=(-1.0, -1.0), high=(1.0, 1.0), size=(15, 15), goal_radius=0.15)


def toy_spec(with_map: bool = False) -> TaskSpec:
    return TaskSpec(
        name="toy-map" if with_map else "toy-point",
        observation=ArraySpec((4,), np.float32),
        goal=ArraySpec((2,), np.float32, -1.0, 1.0),
        action=ArraySpec((2,), np.float32, -1.0, 1.0),
        occupancy_map=ArraySpec((3, 15, 15), np.uint8) if with_map else None,
        map_grid=GRID if with_map else None,
        success_reward=1.0,
    )


class ToyTask(GoalTask):
    def __init__(self, with_map: bool = False) -> None:
        self.spec = toy_spec(with_map)
        self.coverage_grid = CoverageGrid(np.array([-1.0, -1.0]), np.array([1.0, 1.0]), (10, 10))
        self._pos = np.zeros(2)
        self._vel = np.zeros(2)
        self._goal: np.ndarray | None = None
        obstacles = np.zeros((15, 15), np.uint8)
        obstacles[7, 3:12] = 1
        self._obstacles = obstacles

    def reset(self, seed: int | None = None) -> StartState:
        rng = np.random.default_rng(seed)
        self._pos = rng.uniform(-0.5, 0.5, 2)
        self._vel = np.zeros(2)
        self._goal = self.sample_random_goal(rng)
        return StartState(self.spec.name, self._pos.tobytes())

    def restore(self, state: StartState) -> None:
        self._pos = np.frombuffer(state.data, dtype=np.float64).copy()
        self._vel = np.zeros(2)

    def set_goal(self, goal: np.ndarray | None) -> None:
        self._goal = None if goal is None else np.asarray(goal, np.float32).copy()

    def observe(self) -> TaskObservation:
        vector = np.concatenate([self._pos, self._vel]).astype(np.float32)
        maps = None
        if self.spec.occupancy_map is not None:
            goal_channel = (GRID.disk(self._goal) if self._goal is not None
                            else np.zeros((15, 15), np.uint8))
            maps = np.stack([GRID.disk(self._pos), self._obstacles, goal_channel])
        goal = None if self._goal is None else self._goal.copy()
        return TaskObservation(vector, self.achieved_goal(), goal, maps)

    def step(self, action: np.ndarray) -> TaskObservation:
        action = check_action(action, self.spec.action)
        self._vel = 0.1 * action.astype(np.float64)
        self._pos = np.clip(self._pos + self._vel, -1.0, 1.0)
        return self.observe()

    def achieved_goal(self) -> np.ndarray:
        return self._pos.astype(np.float32)

    def goal_validity(self, goal: np.ndarray) -> GoalValidity:
        if np.all(np.abs(goal) <= 0.9):
            return GoalValidity(True)
        return GoalValidity(False, "outside [-0.9, 0.9]^2")

    def sample_random_goal(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(-0.9, 0.9, 2).astype(np.float32)

    def is_success(self, achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
        distance = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        return distance < 0.1
