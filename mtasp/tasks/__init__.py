"""Goal tasks: the driving simulator (block, racetrack) and FetchReach-style robotics tasks.

``make_task(name, **options)`` builds a task by name; ``task_spec(name, **options)`` gives
its :class:`TaskSpec` without building a simulator (networks are built from specs).
"""

from mtasp.tasks import gym_env as _gym_env  # noqa: F401 - registers the MTASP/* Gymnasium ids
from mtasp.tasks.base import (
    ArraySpec,
    CoverageGrid,
    GoalTask,
    GoalValidity,
    InvalidActionError,
    MapGrid,
    StartState,
    TaskObservation,
    TaskSpec,
)
from mtasp.tasks.catalog import TASK_NAMES, make_task, task_spec

__all__ = [
    "TASK_NAMES", "ArraySpec", "CoverageGrid", "GoalTask", "GoalValidity", "InvalidActionError", "MapGrid",
    "StartState", "TaskObservation", "TaskSpec", "make_task", "task_spec",
]
