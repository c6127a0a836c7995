"""The PyBullet driving simulator: a car in a walled arena, driven to (x, y) goals.

Tasks (listed in the task catalog, :mod:`mtasp.tasks.catalog`):

* ``driving-block`` - randomised box obstacles (count and size configurable);
* ``driving-racetrack`` - a closed track between an inner and an outer wall.

``make_*_task(**options)`` builds a task; ``*_task_spec(**options)`` gives its spec from the
same options without PyBullet. Options: ``seed``, the arena's (``n_obstacles``,
``obstacle_size``, ``rotate_obstacles``) and :class:`DrivingConfig`'s fields
(``control_dt``, ``substeps``, ``success_radius``...). See ``docs/driving.md``.

Beside the tasks: :mod:`~mtasp.tasks.driving.oracle` (the reachability oracle, A* and pure
pursuit, and a random driver: the ceiling and floor of every driving table) and
:mod:`~mtasp.tasks.driving.video` (GIFs of evaluation turns).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from mtasp.tasks.base import TaskSpec
from mtasp.tasks.driving.arena import Arena, BlockArena, Layout, RacetrackArena
from mtasp.tasks.driving.car import CarParams
from mtasp.tasks.driving.spec import MAP_CHANNELS, OBSERVATION_LAYOUT, DrivingConfig, driving_spec

if TYPE_CHECKING:  # the simulator (PyBullet) is imported only when a task is built
    from mtasp.tasks.driving.task import DrivingTask

BLOCK = "driving-block"
RACETRACK = "driving-racetrack"

_ARENA_OPTIONS = ("n_obstacles", "obstacle_size", "rotate_obstacles")


def _arena_and_config(arena_type: type[Arena], options: dict[str, Any]) -> tuple[Arena, DrivingConfig]:
    known = set(_ARENA_OPTIONS) | set(DrivingConfig.__dataclass_fields__)
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(f"unknown driving task option(s) {unknown}; known: {sorted(known)}")
    arena_options = {k: v for k, v in options.items() if k in _ARENA_OPTIONS}
    size = arena_options.get("obstacle_size")
    if isinstance(size, int | float):
        arena_options["obstacle_size"] = (float(size), float(size))
    config = DrivingConfig(**{k: v for k, v in options.items() if k not in _ARENA_OPTIONS})
    return arena_type(**arena_options), config


def _make_task(name: str, arena_type: type[Arena], seed: int | None, options: dict[str, Any]) -> DrivingTask:
    from mtasp.tasks.driving.task import DrivingTask

    arena, config = _arena_and_config(arena_type, options)
    return DrivingTask(name, arena, seed=seed, config=config)


def _task_spec(name: str, arena_type: type[Arena], options: dict[str, Any]) -> TaskSpec:
    arena, config = _arena_and_config(arena_type, options)
    return driving_spec(name, arena, config)


def make_block_task(*, seed: int | None = None, **options: Any) -> DrivingTask:
    """The block task: 5 boxes of 2x2 m by default, all re-drawn at every reset."""
    return _make_task(BLOCK, BlockArena, seed, options)


def block_task_spec(*, seed: int | None = None, **options: Any) -> TaskSpec:
    return _task_spec(BLOCK, BlockArena, options)


def make_racetrack_task(*, seed: int | None = None, **options: Any) -> DrivingTask:
    """The racetrack task: drive around a closed rounded-rectangle track (no obstacles by default)."""
    return _make_task(RACETRACK, RacetrackArena, seed, options)


def racetrack_task_spec(*, seed: int | None = None, **options: Any) -> TaskSpec:
    return _task_spec(RACETRACK, RacetrackArena, options)


__all__ = [
    "BLOCK", "MAP_CHANNELS", "OBSERVATION_LAYOUT", "RACETRACK", "Arena", "BlockArena", "CarParams",
    "DrivingConfig", "Layout", "RacetrackArena", "block_task_spec", "driving_spec",
    "make_block_task", "make_racetrack_task", "racetrack_task_spec",
]
