"""Gymnasium-Robotics Fetch environments behind the :class:`~mtasp.tasks.base.GoalTask` interface.

:class:`GymRoboticsTask` adapts any MuJoCo GoalEnv with the Fetch structure (``achieved_goal``
/ ``desired_goal`` observations, a ``goal`` attribute, ``_sample_goal``,
``initial_gripper_xpos``, ``target_range``, ``target_offset``, ``distance_threshold``).
An environment is described by a small :class:`FetchTaskConfig`; ``fetch-reach``
(FetchReach-v4) and ``fetch-push`` (FetchPush-v4) are the two shipped here.
See ``docs/robotics.md`` for how to add another one.

Semantics shared by every task of this module:

* ``reset(seed)`` runs the env's own reset (its start-state and goal distributions) and
  sets the env's sampled goal as the desired goal; the teacher clears it with
  ``set_goal(None)``.
* Start states are exact: MuJoCo's full integration state (``mjSTATE_INTEGRATION``) plus
  the desired goal, serialised by :func:`encode_snapshot` (layout documented there).
* Rewards are sparse: ``success_reward`` (1.0) when the achieved goal is closer than the
  env's ``distance_threshold`` to the desired goal, else 0. (The env's own sparse reward is
  this minus one.)
* Actions are clipped to [-1, 1]; NaN/inf raise :class:`InvalidActionError` before the
  simulator is touched.

MuJoCo and Gymnasium-Robotics are imported only when a task is built, so specs
(``fetch_reach_spec()``) are free.
"""

from __future__ import annotations

import contextlib
import io
import struct
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from mtasp.tasks.base import (
    ArraySpec,
    CoverageGrid,
    GoalTask,
    GoalValidity,
    StartState,
    TaskObservation,
    TaskSpec,
    check_action,
    check_goal,
)

GOAL_DIM = 3      # every Fetch env's goal is a Cartesian position
ACTION_DIM = 4    # dx, dy, dz of the gripper plus the finger command
# fetch_env.BaseFetchEnv._sample_goal lifts half of the in-the-air targets by U(0, 0.45).
_AIR_HEIGHT = 0.45


class SnapshotError(ValueError):
    """A start state's bytes are not a snapshot of this task (wrong task, version or size)."""


@dataclass(frozen=True)
class FetchTaskConfig:
    """Everything the adapter needs to know about one Fetch-structured env.

    ``goal_low`` / ``goal_high`` are the static bounds of valid goals, for
    :func:`FetchTaskConfig.spec` (no simulator is built for a spec). They are the env's
    target box (``initial_gripper_xpos + target_offset +/- target_range``; on the table top
    at ``height_offset`` for object tasks) widened by ``goal_slack``, and the tests check
    them against the live env. ``goal_slack`` absorbs float32 rounding and, for an object
    resting on the table, the contact jitter of its height.
    """

    name: str
    gym_id: str
    observation_dim: int
    goal_low: tuple[float, float, float]
    goal_high: tuple[float, float, float]
    goal_slack: tuple[float, float, float] = (1e-5, 1e-5, 1e-5)
    coverage_bins: tuple[int, int, int] = (5, 5, 5)
    success_reward: float = 1.0
    env_kwargs: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))

    def spec(self) -> TaskSpec:
        """The static :class:`TaskSpec` (vector observations, no occupancy map)."""
        return TaskSpec(
            name=self.name,
            observation=ArraySpec((self.observation_dim,), np.float32),
            goal=ArraySpec((GOAL_DIM,), np.float32, np.array(self.goal_low), np.array(self.goal_high)),
            action=ArraySpec((ACTION_DIM,), np.float32, -1.0, 1.0),
            success_reward=self.success_reward,
        )

    def make(self, seed: int | None = None, **env_kwargs: Any) -> GymRoboticsTask:
        """Build the task; ``env_kwargs`` override the config's keyword arguments to ``gym.make``."""
        return GymRoboticsTask(self, seed=seed, **env_kwargs)


# --- snapshot byte layout ------------------------------------------------------------
#
# All fields little-endian:
#
#   offset  size            field
#   0       4               magic b"MTRB" (MT-ASP robotics)
#   4       2   uint16      layout version (SNAPSHOT_VERSION)
#   6       2   uint16      n = length of the task name in bytes
#   8       n               task name, UTF-8 (e.g. b"fetch-reach")
#   8+n     4   uint32      k = number of float64 in the MuJoCo integration state
#   12+n    2   uint16      d = goal dimension
#   14+n    1   uint8       1 if a desired goal is set, else 0
#   15+n    8k  float64[k]  mj_getState(model, data, mjSTATE_INTEGRATION)
#   15+n+8k 4d  float32[d]  desired goal (zeros when none is set)
#
# The integration state holds time, qpos, qvel, act, warm start, ctrl, applied forces,
# mocap poses and equality activations: everything mj_step reads. The remaining
# Python-side state of a Fetch env (initial_gripper_xpos, height_offset, the mocap weld
# data) is fixed when the env is built, so a fresh instance restores the same world.

SNAPSHOT_MAGIC = b"MTRB"
SNAPSHOT_VERSION = 1
_PREFIX = struct.Struct("<4sHH")
_SIZES = struct.Struct("<IHB")


def encode_snapshot(task: str, state: np.ndarray, goal: np.ndarray | None, goal_dim: int) -> bytes:
    """Serialise a MuJoCo integration state and a desired goal (layout above)."""
    name = task.encode("utf-8")
    goal_bytes = (np.zeros(goal_dim, "<f4") if goal is None else np.asarray(goal, "<f4")).tobytes()
    return b"".join([
        _PREFIX.pack(SNAPSHOT_MAGIC, SNAPSHOT_VERSION, len(name)),
        name,
        _SIZES.pack(len(state), goal_dim, goal is not None),
        np.asarray(state, "<f8").tobytes(),
        goal_bytes,
    ])


def decode_snapshot(data: bytes, task: str, state_size: int,
                    goal_dim: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Parse :func:`encode_snapshot` bytes for ``task``; raise :class:`SnapshotError` on mismatch."""
    if len(data) < _PREFIX.size or data[:4] != SNAPSHOT_MAGIC:
        raise SnapshotError(f"not a robotics snapshot for task '{task}' (bad magic bytes)")
    _, version, name_len = _PREFIX.unpack_from(data)
    if version != SNAPSHOT_VERSION:
        raise SnapshotError(f"snapshot layout version {version}, expected {SNAPSHOT_VERSION}")
    name = data[_PREFIX.size:_PREFIX.size + name_len].decode("utf-8", errors="replace")
    if name != task:
        raise SnapshotError(f"snapshot of task '{name}' cannot be restored into task '{task}'")
    offset = _PREFIX.size + name_len
    k, d, has_goal = _SIZES.unpack_from(data, offset)
    offset += _SIZES.size
    expected = offset + 8 * state_size + 4 * goal_dim
    if (k, d) != (state_size, goal_dim) or len(data) != expected:
        raise SnapshotError(
            f"snapshot of '{task}' holds {k} state values and a {d}-d goal in {len(data)} bytes; "
            f"this build expects {state_size} and {goal_dim} in {expected} bytes "
            "(was it recorded with another MuJoCo or env version?)")
    state = np.frombuffer(data, "<f8", k, offset).astype(np.float64)
    goal = np.frombuffer(data, "<f4", d, offset + 8 * k).astype(np.float32)
    return state, (goal if has_goal else None)


# --- the adapter ---------------------------------------------------------------------

def _make_env(gym_id: str, env_kwargs: Mapping[str, Any]) -> Any:
    """The raw (unwrapped) env: no TimeLimit, the horizon is the caller's business."""
    import gymnasium as gym

    # Its import prints a notice about the Adroit hand envs' rewards to stderr (in every
    # service log); it does not concern the Fetch envs.
    with contextlib.redirect_stderr(io.StringIO()):
        import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    return gym.make(gym_id, disable_env_checker=True, **env_kwargs).unwrapped


class FetchObserver:
    """``env._get_obs()`` of a Fetch env with every MuJoCo id resolved once: the same arrays, bit for bit.

    gymnasium-robotics looks up the site and every robot joint by name at each step (45
    ``mj_name2id`` calls per observation of FetchReach, a quarter of a step's time) to read
    the two finger joints it keeps. Here the ids are resolved when the task is built and the
    arithmetic is the library's, in its order (``MujocoFetchEnv.generate_mujoco_observations``
    and ``BaseFetchEnv._get_obs`` of the pinned 1.4.2; ``tests/tasks/test_robotics.py`` checks
    the equality on random trajectories of every Fetch task).
    """

    def __init__(self, env: Any, mujoco: Any) -> None:
        from gymnasium_robotics.utils import rotations

        model = env.model
        self._env, self._mujoco, self._rotations = env, mujoco, rotations
        robot = [name for name in env._model_names.joint_names if name.startswith("robot")]
        fingers = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name) for name in robot[-2:]]
        self._finger_qpos = np.array([model.jnt_qposadr[j] for j in fingers])
        self._finger_qvel = np.array([model.jnt_dofadr[j] for j in fingers])
        self._grip = self._site("robot0:grip")
        self._object = self._site("object0") if env.has_object else None
        self._dt = env.n_substeps * model.opt.timestep

    def _site(self, name: str) -> int:
        site = self._mujoco.mj_name2id(self._env.model, self._mujoco.mjtObj.mjOBJ_SITE, name)
        if site == -1:
            raise TypeError(f"the env has no site '{name}': not a Fetch model")
        return int(site)

    def _velocity(self, site: int, rotational: bool = False) -> np.ndarray:
        jacobian = np.zeros((3, self._env.model.nv))
        if rotational:
            self._mujoco.mj_jacSite(self._env.model, self._env.data, None, jacobian, site)
        else:
            self._mujoco.mj_jacSite(self._env.model, self._env.data, jacobian, None, site)
        return jacobian @ self._env.data.qvel

    def __call__(self) -> dict[str, np.ndarray]:
        data = self._env.data
        grip_pos = data.site_xpos[self._grip]
        grip_velp = self._velocity(self._grip) * self._dt
        gripper_state = data.qpos[self._finger_qpos]
        gripper_vel = data.qvel[self._finger_qvel] * self._dt
        if self._object is None:
            object_pos = object_rot = object_velp = object_velr = object_rel_pos = np.zeros(0)
            achieved = grip_pos.copy()
        else:
            object_pos = data.site_xpos[self._object]
            object_rot = self._rotations.mat2euler(data.site_xmat[self._object].reshape(3, 3))
            object_velp = self._velocity(self._object) * self._dt
            object_velr = self._velocity(self._object, rotational=True) * self._dt
            object_rel_pos = object_pos - grip_pos
            object_velp -= grip_velp
            achieved = np.squeeze(object_pos.copy())
        vector = np.concatenate([grip_pos, object_pos.ravel(), object_rel_pos.ravel(), gripper_state,
                                 object_rot.ravel(), object_velp.ravel(), object_velr.ravel(), grip_velp,
                                 gripper_vel])
        return {"observation": vector, "achieved_goal": achieved.copy(),
                "desired_goal": self._env.goal.copy()}


class GymRoboticsTask(GoalTask):
    """A Fetch-structured Gymnasium-Robotics GoalEnv as an exactly restorable goal task."""

    def __init__(self, config: FetchTaskConfig, seed: int | None = None, **env_kwargs: Any) -> None:
        import mujoco

        self.config = config
        self.name = config.name
        self.spec = config.spec()
        self._mujoco = mujoco
        self._env = _make_env(config.gym_id, {**config.env_kwargs, **env_kwargs})
        self._check_structure()
        self._observer = FetchObserver(self._env, mujoco)
        self._state_kind = mujoco.mjtState.mjSTATE_INTEGRATION
        self._state_size = mujoco.mj_stateSize(self._env.model, self._state_kind)
        self._state_buffer = np.empty(self._state_size, dtype=np.float64)
        # Seeds the env's own generator once; reset(None) then continues that stream.
        self._env.reset(seed=seed)
        self._goal_low, self._goal_high = self._live_goal_box()
        self.coverage_grid = CoverageGrid(self._goal_low, self._goal_high, config.coverage_bins)
        self._goal: np.ndarray | None = None
        # The env's observation dict, computed on demand: _get_obs costs ~0.2 ms, eight
        # times a restore, and a restore is not always followed by an observation.
        self._cached_obs: dict[str, np.ndarray] | None = None

    # -- construction helpers

    def _check_structure(self) -> None:
        """Fail early, naming what is missing, when the env is not of the Fetch structure."""
        required = ("model", "data", "goal", "_sample_goal", "_get_obs", "initial_gripper_xpos",
                    "target_range", "target_offset", "distance_threshold", "has_object", "n_substeps",
                    "_model_names", "_set_action", "_mujoco_step", "_step_callback")
        missing = [attr for attr in required if not hasattr(self._env, attr)]
        if missing:
            raise TypeError(f"{self.config.gym_id} is not a Fetch-structured MuJoCo GoalEnv: "
                            f"it lacks {', '.join(missing)}")
        obs_dim = self._env.observation_space["observation"].shape
        if obs_dim != self.spec.observation.shape:
            raise ValueError(f"{self.config.gym_id} observations have shape {obs_dim}, "
                             f"config '{self.name}' says {self.spec.observation.shape}")

    def _live_goal_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The env's target box, widened by the config's slack, as the env defines it."""
        env = self._env
        centre = np.asarray(env.initial_gripper_xpos[:3], dtype=np.float64) + env.target_offset
        low, high = centre - env.target_range, centre + env.target_range
        if env.has_object:
            # Object goals lie on the table top, or up to _AIR_HEIGHT above it.
            low[2] = high[2] = env.height_offset
            if env.target_in_the_air:
                high[2] += _AIR_HEIGHT
        slack = np.asarray(self.config.goal_slack)
        return low - slack, high + slack

    @property
    def env(self) -> Any:
        """The unwrapped Gymnasium-Robotics env (for rendering or inspection; don't step it)."""
        return self._env

    @property
    def goal_box(self) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high)`` of valid goals, from the live env."""
        return self._goal_low.copy(), self._goal_high.copy()

    @property
    def distance_threshold(self) -> float:
        return float(self._env.distance_threshold)

    # -- GoalTask

    def reset(self, seed: int | None = None) -> StartState:
        """Run the env's reset and set its sampled goal as the desired goal; return the snapshot."""
        self._cached_obs = self._env.reset(seed=seed)[0]
        self.set_goal(self._env.goal)
        return self.snapshot()

    def snapshot(self) -> StartState:
        """The exact current state (MuJoCo integration state plus the desired goal)."""
        self._mujoco.mj_getState(self._env.model, self._env.data, self._state_buffer,
                                 self._state_kind)
        return StartState(self.name, encode_snapshot(self.name, self._state_buffer, self._goal,
                                                     GOAL_DIM))

    def restore(self, state: StartState) -> None:
        """``mj_setState`` + ``mj_forward`` from ``state``, and its desired goal."""
        if state.task != self.name:
            raise SnapshotError(f"start state of task '{state.task}' cannot be restored into "
                                f"task '{self.name}'")
        values, goal = decode_snapshot(state.data, self.name, self._state_size, GOAL_DIM)
        env = self._env
        self._mujoco.mj_setState(env.model, env.data, values, self._state_kind)
        # mj_forward recomputes the derived quantities (xpos, site poses) that the next
        # step's mocap update and the observation read.
        self._mujoco.mj_forward(env.model, env.data)
        self.set_goal(goal)
        self._cached_obs = None

    def set_goal(self, goal: np.ndarray | None) -> None:
        """Set the desired goal (any finite 3-d point; see :meth:`goal_validity`), or clear it."""
        if goal is None:
            self._goal = None
            return
        self._goal = check_goal(goal, self.spec.goal)
        # The env's own goal only feeds its desired_goal, reward and target marker; keep it
        # in step with ours so render() and env.compute_reward agree with this task.
        self._env.goal = self._goal.astype(np.float64)

    def observe(self) -> TaskObservation:
        raw = self._raw_obs()
        return TaskObservation(
            vector=raw["observation"].astype(np.float32),
            achieved_goal=raw["achieved_goal"].astype(np.float32),
            desired_goal=None if self._goal is None else self._goal.copy(),
        )

    def step(self, action: np.ndarray) -> TaskObservation:
        """One control step (``n_substeps`` MuJoCo steps); the action is clipped to [-1, 1].

        ``RobotEnv.step`` without what this task does not read (its reward, success and info):
        the same action, simulation and callback, and the observation from :class:`FetchObserver`.
        """
        action = check_action(action, self.spec.action)
        env = self._env
        action = np.clip(action, env.action_space.low, env.action_space.high)
        env._set_action(action)
        env._mujoco_step(action)
        env._step_callback()
        self._cached_obs = None
        return self.observe()

    def achieved_goal(self) -> np.ndarray:
        """Gripper position (reach) or object position (object tasks), float32[3]."""
        return self._raw_obs()["achieved_goal"].astype(np.float32)

    def goal_validity(self, goal: np.ndarray) -> GoalValidity:
        """Valid when finite, 3-d and inside the env's target box (see :attr:`goal_box`)."""
        try:
            goal = check_goal(goal, self.spec.goal)
        except ValueError as error:
            return GoalValidity(False, str(error))
        outside = [axis for axis in range(GOAL_DIM)
                   if not self._goal_low[axis] <= goal[axis] <= self._goal_high[axis]]
        if outside:
            details = ", ".join(
                f"{'xyz'[axis]}={goal[axis]:.4f} not in "
                f"[{self._goal_low[axis]:.4f}, {self._goal_high[axis]:.4f}]" for axis in outside)
            return GoalValidity(False, f"goal outside the target box: {details}")
        return GoalValidity(True)

    def sample_random_goal(self, rng: np.random.Generator) -> np.ndarray:
        """A goal from the env's own ``_sample_goal``, drawing from ``rng`` instead of the env's."""
        with self._env_random(rng):
            goal = self._env._sample_goal()
        return np.asarray(goal, dtype=np.float32)

    def is_success(self, achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
        """``|achieved - desired| < distance_threshold`` over ``[..., 3]`` batches (broadcast)."""
        achieved = np.asarray(achieved_goal, dtype=np.float64)
        desired = np.asarray(desired_goal, dtype=np.float64)
        for label, array in (("achieved_goal", achieved), ("desired_goal", desired)):
            if array.shape[-1:] != (GOAL_DIM,):
                raise ValueError(f"{label} has shape {array.shape}, expected [..., {GOAL_DIM}]")
        return np.linalg.norm(achieved - desired, axis=-1) < self._env.distance_threshold

    def close(self) -> None:
        self._env.close()

    # -- helpers

    def _raw_obs(self) -> dict[str, np.ndarray]:
        if self._cached_obs is None:
            self._cached_obs = self._observer()
        return self._cached_obs

    @contextmanager
    def _env_random(self, rng: np.random.Generator) -> Iterator[None]:
        """Let the env's samplers draw from ``rng``, leaving the env's own stream untouched."""
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        own = self._env.np_random
        self._env.np_random = rng
        try:
            yield
        finally:
            self._env.np_random = own


# --- the shipped tasks ---------------------------------------------------------------
# Goal boxes measured from the live envs (gymnasium-robotics 1.4.2, mujoco 3.11.0) and
# checked against them by tests/tasks/test_robotics.py.

FETCH_REACH = FetchTaskConfig(
    name="fetch-reach",
    gym_id="FetchReach-v4",
    observation_dim=10,
    # initial gripper (1.341834, 0.749101, 0.534732) +/- 0.15, widened by 1e-5
    goal_low=(1.191824, 0.599091, 0.384722),
    goal_high=(1.491844, 0.899111, 0.684742),
)

FETCH_PUSH = FetchTaskConfig(
    name="fetch-push",
    gym_id="FetchPush-v4",
    observation_dim=25,
    # (x, y): initial gripper (1.363127, 0.749099) +/- 0.15 on the table;
    # z: the resting block's centre height 0.424892 +/- 1 cm of contact jitter
    goal_low=(1.213117, 0.599089, 0.414892),
    goal_high=(1.513137, 0.899109, 0.434892),
    goal_slack=(1e-5, 1e-5, 0.01),
    coverage_bins=(5, 5, 1),
)

make_fetch_reach = FETCH_REACH.make
fetch_reach_spec = FETCH_REACH.spec
make_fetch_push = FETCH_PUSH.make
fetch_push_spec = FETCH_PUSH.spec
