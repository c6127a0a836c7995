"""The goal-task interface every MT-ASP task implements.

A *goal task* is a resettable, restorable, goal-conditioned world. The in-process
Algorithm 1 loop (``mtasp.learning.loop``) and the Cogment environment service both drive
tasks only through this interface:

1. ``s0 = task.reset(seed)`` samples a start state and returns an exact snapshot.
2. The teacher acts with ``task.set_goal(None)`` and ``task.step(action)``; its goal is
   ``task.achieved_goal()`` when it stops.
3. ``task.restore(s0)`` and ``task.set_goal(g)`` put the world back, bit for bit, and
   the student acts towards ``g``.

Rewards and success are pure, vectorised functions of (achieved, desired) goal batches,
following Gymnasium-Robotics' ``compute_reward`` contract, so a learner can relabel
transitions without a live environment.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True, eq=False, init=False)
class ArraySpec:
    """Shape, dtype and (optional) bounds of one array.

    It takes any dtype-like and any array-like bounds (a scalar broadcasts) and stores them
    as an ``np.dtype`` and arrays of ``shape``.
    """

    shape: tuple[int, ...]
    dtype: np.dtype
    low: np.ndarray | None
    high: np.ndarray | None

    def __init__(self, shape: tuple[int, ...], dtype: npt.DTypeLike,
                 low: npt.ArrayLike | None = None, high: npt.ArrayLike | None = None) -> None:
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "dtype", np.dtype(dtype))
        object.__setattr__(self, "low", self._bound(low))
        object.__setattr__(self, "high", self._bound(high))

    def _bound(self, value: npt.ArrayLike | None) -> np.ndarray | None:
        if value is None:
            return None
        return np.broadcast_to(np.asarray(value, dtype=self.dtype), self.shape).copy()

    @property
    def size(self) -> int:
        return int(np.prod(self.shape))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ArraySpec):
            return NotImplemented
        return (self.shape == other.shape and self.dtype == other.dtype
                and _same_bound(self.low, other.low) and _same_bound(self.high, other.high))

    # Not hashable (mutable numpy bounds): defining __eq__ sets __hash__ to None, and eq=False
    # keeps the dataclass from adding one back.


def _same_bound(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is b
    return bool(np.array_equal(a, b))


@dataclass(frozen=True)
class TaskSpec:
    """Everything a network or a codec needs to know about a task, without a live env.

    ``observation`` is the task's state vector (no goal). ``occupancy_map`` is the
    binary ``uint8[3, H, W]`` map (channels: car, obstacles, goal), or ``None`` for tasks
    with vector observations only; ``map_grid`` is its geometry. ``success_reward`` is the
    sparse reward at the goal (+5 for driving).
    """

    name: str
    observation: ArraySpec
    goal: ArraySpec
    action: ArraySpec
    occupancy_map: ArraySpec | None = None
    map_grid: MapGrid | None = None
    success_reward: float = 1.0

    def __post_init__(self) -> None:
        if (self.occupancy_map is None) != (self.map_grid is None):
            raise ValueError(f"task '{self.name}': occupancy_map and map_grid go together "
                             "(give both or neither)")
        if self.occupancy_map is not None and self.map_grid is not None \
                and tuple(self.occupancy_map.shape[-2:]) != tuple(self.map_grid.size):
            raise ValueError(f"task '{self.name}': occupancy_map {self.occupancy_map.shape} does not match "
                             f"map_grid.size {self.map_grid.size}")

    def require_map_grid(self) -> MapGrid:
        """The map's geometry, for code that runs on map tasks only; ValueError for a vector task."""
        if self.map_grid is None:
            raise ValueError(f"task '{self.name}' has no occupancy map")
        return self.map_grid

    def map_size(self) -> tuple[int, int]:
        """``(rows, cols)`` of the occupancy map; ValueError for a vector task."""
        rows, cols = self.require_map_grid().size
        return rows, cols


@dataclass(frozen=True)
class CoverageGrid:
    """A regular grid over the goal space, for the goal-coverage metric.

    The driving tasks use 50x50 cells over the arena; FetchReach 5x5x5 over its target box.
    """

    low: np.ndarray
    high: np.ndarray
    bins: tuple[int, ...]

    def cell_index(self, goals: np.ndarray) -> np.ndarray:
        """Flat cell index of each goal in a ``[..., goal_dim]`` batch (clipped into the grid)."""
        goals = np.asarray(goals, dtype=np.float64)
        bins = np.asarray(self.bins)
        fraction = (goals - self.low) / (self.high - self.low)
        cells = np.clip(np.floor(fraction * bins).astype(np.int64), 0, bins - 1)
        return np.ravel_multi_index(tuple(np.moveaxis(cells, -1, 0)), self.bins)

    def coverage(self, goals: np.ndarray) -> float:
        """Fraction of the grid's cells that hold at least one goal."""
        goals = np.asarray(goals).reshape(-1, len(self.bins))
        if len(goals) == 0:
            return 0.0
        return len(np.unique(self.cell_index(goals))) / int(np.prod(self.bins))


@dataclass(frozen=True)
class MapGrid:
    """The world-frame raster of the occupancy map: ``size`` cells over ``[low, high]`` in (x, y).

    Row ``r`` covers y from high to low (image convention: row 0 is the top), column ``c``
    covers x from low to high. It is pure geometry, so a learner can redraw the goal
    channel of a relabelled observation without a simulator.
    """

    low: tuple[float, float]
    high: tuple[float, float]
    size: tuple[int, int]          # (rows, cols)
    goal_radius: float             # radius of the goal disk drawn in channel 2

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) of every cell centre, each ``float64[rows, cols]``."""
        rows, cols = self.size
        xs = self.low[0] + (np.arange(cols) + 0.5) * (self.high[0] - self.low[0]) / cols
        ys = self.high[1] - (np.arange(rows) + 0.5) * (self.high[1] - self.low[1]) / rows
        return np.meshgrid(xs, ys)

    def disk(self, centres: np.ndarray, radius: float | None = None) -> np.ndarray:
        """``uint8[..., rows, cols]``: 1 where a cell centre lies within ``radius`` of a centre."""
        radius = self.goal_radius if radius is None else radius
        centres = np.asarray(centres, dtype=np.float64)
        x, y = self.cell_centres()
        dx = x - centres[..., 0, None, None]
        dy = y - centres[..., 1, None, None]
        return (dx * dx + dy * dy <= radius * radius).astype(np.uint8)


@dataclass(frozen=True)
class StartState:
    """An exact, serialisable snapshot of a start state s0.

    ``data`` is task-specific bytes; ``restore`` of the same task reproduces the world
    bitwise. It crosses process boundaries (the goal dataset, offline trials) as bytes.
    """

    task: str
    data: bytes = field(repr=False)


@dataclass(frozen=True)
class TaskObservation:
    """One observation of the current state."""

    vector: np.ndarray                       # float32[observation.shape]
    achieved_goal: np.ndarray                # float32[goal.shape]
    desired_goal: np.ndarray | None          # float32[goal.shape], None when no goal is set
    occupancy_map: np.ndarray | None = None  # uint8[3, H, W] or None


@dataclass(frozen=True)
class GoalValidity:
    valid: bool
    reason: str = ""

    def __bool__(self) -> bool:
        return self.valid


class InvalidActionError(ValueError):
    """An action contains NaN or inf, or has the wrong shape."""


class GoalTask(abc.ABC):
    """The interface of a goal-conditioned, restorable task.

    Out-of-bounds actions are clipped to ``spec.action``; non-finite actions raise
    :class:`InvalidActionError` without touching the simulator.
    """

    spec: TaskSpec
    coverage_grid: CoverageGrid

    @abc.abstractmethod
    def reset(self, seed: int | None = None) -> StartState:
        """Sample a new start state (layout included) and return its exact snapshot."""

    @abc.abstractmethod
    def restore(self, state: StartState) -> None:
        """Put the world back into ``state`` exactly (bitwise), without rebuilding it."""

    @abc.abstractmethod
    def set_goal(self, goal: np.ndarray | None) -> None:
        """Set the desired goal (the student's), or clear it (the teacher's view)."""

    @abc.abstractmethod
    def observe(self) -> TaskObservation:
        """The observation of the current state."""

    @abc.abstractmethod
    def step(self, action: np.ndarray) -> TaskObservation:
        """Apply one action (clipped to bounds) for one control step; return the new observation."""

    @abc.abstractmethod
    def achieved_goal(self) -> np.ndarray:
        """The goal the current state achieves (float32[goal_dim])."""

    @abc.abstractmethod
    def goal_validity(self, goal: np.ndarray) -> GoalValidity:
        """Whether ``goal`` is a valid goal, and why not when it is not."""

    @abc.abstractmethod
    def sample_random_goal(self, rng: np.random.Generator) -> np.ndarray:
        """A valid goal from the task's own evaluation distribution."""

    @abc.abstractmethod
    def is_success(self, achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
        """Vectorised success over ``[..., goal_dim]`` batches: a bool array of shape ``[...]``."""

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray,
                       info: object = None) -> np.ndarray:
        """Vectorised sparse reward: ``spec.success_reward`` on success, else 0."""
        success = self.is_success(achieved_goal, desired_goal)
        return np.where(success, self.spec.success_reward, 0.0).astype(np.float32)

    def is_valid_goal(self, goal: np.ndarray) -> bool:
        return self.goal_validity(goal).valid

    def render(self) -> np.ndarray:
        """A top-down (or camera) RGB ``uint8[H, W, 3]`` image of the current state."""
        raise NotImplementedError(f"{type(self).__name__} does not render")

    def close(self) -> None:  # noqa: B027 - optional hook; most tasks have nothing to release
        """Release the simulator."""


def check_action(action: np.ndarray, spec: ArraySpec) -> np.ndarray:
    """Validate an action and clip it into bounds (documented behaviour for every task)."""
    action = _checked("action", action, spec, np.float64, InvalidActionError)
    if spec.low is not None:  # np.clip's result, for finite values, without its wrapper's cost per step
        action = np.maximum(action, spec.low)
        if spec.high is not None:
            action = np.minimum(action, spec.high)
    return action.astype(spec.dtype)


def check_goal(goal: np.ndarray, spec: ArraySpec) -> np.ndarray:
    """Validate a goal's shape and finiteness; raise ``ValueError`` naming the problem."""
    return _checked("goal", goal, spec, np.float32, ValueError)


def _checked(what: str, value: np.ndarray, spec: ArraySpec, dtype: type,
             error: type[ValueError]) -> np.ndarray:
    """``value`` as ``dtype``, with ``spec``'s shape and finite, else ``error`` naming the problem."""
    value = np.asarray(value, dtype=dtype)
    if value.shape != spec.shape:
        raise error(f"{what} has shape {value.shape}, expected {spec.shape}")
    if not np.isfinite(value).all():
        raise error(f"{what} contains NaN or inf: {value.tolist()}")
    return value
