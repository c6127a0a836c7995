"""A Gymnasium goal environment over any :class:`~mtasp.tasks.base.GoalTask`.

:class:`GoalTaskEnv` follows the ``gymnasium_robotics.core.GoalEnv`` contract (dict
observations with ``observation``, ``achieved_goal`` and ``desired_goal``, plus
``occupancy_map`` for map tasks; vectorised ``compute_reward`` / ``compute_terminated`` /
``compute_truncated``) without importing gymnasium-robotics, so HER-style relabelling works
and ``import mtasp.tasks`` stays light.

Registered ids (on ``import mtasp.tasks``)::

    gymnasium.make("MTASP/DrivingBlock-v0", horizon=300)
    gymnasium.make("MTASP/DrivingRacetrack-v0", task_options={"seed": 0}, render_mode="rgb_array")

Episodes: ``reset`` draws a start state and a random valid desired goal from the env's seeded
generator (``options={"start_state": s0, "goal": g}`` replays a given pair); an episode
terminates on success and is truncated after ``horizon`` steps.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mtasp.tasks.base import ArraySpec, GoalTask, StartState
from mtasp.tasks.catalog import make_task

GYM_IDS: dict[str, str] = {
    "MTASP/DrivingBlock-v0": "driving-block",
    "MTASP/DrivingRacetrack-v0": "driving-racetrack",
}


def _box(spec: ArraySpec) -> spaces.Box:
    low: float | np.ndarray
    high: float | np.ndarray
    if spec.low is None or spec.high is None:
        info = np.iinfo(spec.dtype) if np.issubdtype(spec.dtype, np.integer) else None
        low, high = (info.min, info.max) if info else (-np.inf, np.inf)
    else:
        low, high = spec.low, spec.high
    return spaces.Box(low=low, high=high, shape=spec.shape, dtype=spec.dtype)


class GoalTaskEnv(gym.Env):
    """A goal-conditioned Gymnasium env driving one :class:`GoalTask`.

    Args:
        task: a name in the task catalog (:mod:`mtasp.tasks.catalog`; built with ``task_options``)
            or a task instance, which the env then owns (``close`` closes it).
        horizon: steps before an episode is truncated.
        render_mode: ``None`` or ``"rgb_array"`` (the task's top-down ``render()``).
    """

    # RUF012: Gymnasium's Env declares metadata as a plain class attribute; a ClassVar here clashes with it.
    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 30}  # noqa: RUF012

    def __init__(self, task: str | GoalTask, *, horizon: int = 250, render_mode: str | None = None,
                 task_options: dict[str, Any] | None = None) -> None:
        if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
            raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, "
                             f"got {render_mode!r}")
        if isinstance(task, str):
            task = make_task(task, **(task_options or {}))
        elif task_options:
            raise ValueError("task_options only apply when the task is given by name")
        self.task, self.horizon, self.render_mode = task, int(horizon), render_mode
        spec = task.spec
        goal_space = _box(spec.goal)
        observation: dict[str, spaces.Space] = {
            "observation": _box(spec.observation), "achieved_goal": goal_space, "desired_goal": goal_space}
        if spec.occupancy_map is not None:
            observation["occupancy_map"] = _box(spec.occupancy_map)
        self.observation_space = spaces.Dict(observation)
        self.action_space = _box(spec.action)
        self._steps = 0
        self._goal: np.ndarray | None = None
        self.start_state: StartState | None = None

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"start_state", "goal"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; known: ['goal', 'start_state']")
        if options.get("start_state") is not None:
            self.start_state = options["start_state"]
            self.task.restore(self.start_state)
        else:
            self.start_state = self.task.reset(seed=int(self.np_random.integers(2 ** 63 - 1)))
        goal = options.get("goal")
        self._goal = (self.task.sample_random_goal(self.np_random) if goal is None
                      else np.asarray(goal, dtype=np.float32))
        self.task.set_goal(self._goal)
        self._steps = 0
        observation = self._observation(self.task.observe())
        success = self.task.is_success(observation["achieved_goal"], self._goal)
        return observation, {"is_success": bool(success)}

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Out-of-bounds actions are clipped by the task; NaN or inf raise ``InvalidActionError``."""
        if self._goal is None:
            raise RuntimeError("call reset() before step()")
        observation = self._observation(self.task.step(action))
        self._steps += 1
        achieved, desired = observation["achieved_goal"], observation["desired_goal"]
        info = {"is_success": bool(self.task.is_success(achieved, desired)), "steps": self._steps}
        reward = float(self.compute_reward(achieved, desired, info))
        return (observation, reward, bool(self.compute_terminated(achieved, desired, info)),
                bool(self.compute_truncated(achieved, desired, info)), info)

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """Vectorised sparse reward over ``[..., goal_dim]`` batches (the task's)."""
        return self.task.compute_reward(achieved_goal, desired_goal, info)

    def compute_terminated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray,
                           info: Any) -> np.ndarray:
        """Vectorised: an episode terminates when the goal is reached."""
        return self.task.is_success(achieved_goal, desired_goal)

    def compute_truncated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray,
                          info: Any) -> np.ndarray:
        """Truncated once ``horizon`` steps were taken (``info["steps"]``, per batch item if an array)."""
        steps = np.asarray(info["steps"] if isinstance(info, dict) else info, dtype=np.int64)
        shape = np.broadcast_shapes(np.shape(achieved_goal)[:-1], np.shape(desired_goal)[:-1], steps.shape)
        return np.broadcast_to(steps >= self.horizon, shape)

    def render(self) -> np.ndarray | None:
        return self.task.render() if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        self.task.close()

    def _observation(self, observation: Any) -> dict[str, np.ndarray]:
        result = {"observation": observation.vector, "achieved_goal": observation.achieved_goal,
                  "desired_goal": observation.desired_goal}
        if observation.occupancy_map is not None:
            result["occupancy_map"] = observation.occupancy_map
        return result


def register_envs() -> None:
    """Register the ``MTASP/*`` ids with Gymnasium (idempotent)."""
    for env_id, task in GYM_IDS.items():
        if env_id not in gym.registry:
            gym.register(env_id, entry_point="mtasp.tasks.gym_env:GoalTaskEnv", kwargs={"task": task})


register_envs()
