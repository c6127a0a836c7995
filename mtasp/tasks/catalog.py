"""Task names -> constructors and static specs.

Each entry maps a name to (factory, spec_function). Simulator modules are imported
lazily so that `import mtasp.tasks` stays cheap and a learner can get a spec without
PyBullet or MuJoCo.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

from mtasp.errors import UserError
from mtasp.tasks.base import GoalTask, TaskSpec

# name -> (module, factory attribute, spec attribute); filled in by the task modules' authors.
_TASKS: dict[str, tuple[str, str, str]] = {
    "driving-block": ("mtasp.tasks.driving", "make_block_task", "block_task_spec"),
    "driving-racetrack": ("mtasp.tasks.driving", "make_racetrack_task", "racetrack_task_spec"),
    "fetch-reach": ("mtasp.tasks.robotics", "make_fetch_reach", "fetch_reach_spec"),
    "fetch-push": ("mtasp.tasks.robotics", "make_fetch_push", "fetch_push_spec"),
}

TASK_NAMES: tuple[str, ...] = tuple(_TASKS)
# the PyBullet driving tasks: the ones with an occupancy map, static bodies and a video
DRIVING_TASKS: tuple[str, ...] = tuple(name for name, (module, *_) in _TASKS.items()
                                       if module == "mtasp.tasks.driving")

# simulator module -> the extra of the package that installs it
_EXTRAS = {"pybullet": "driving", "gymnasium_robotics": "robotics", "mujoco": "robotics"}


def _lookup(name: str, which: int) -> Callable[..., Any]:
    if name not in _TASKS:
        known = ", ".join(sorted(_TASKS)) or "(none)"
        raise ValueError(f"unknown task '{name}'; known tasks: {known}")
    try:
        module = importlib.import_module(_TASKS[name][0])
    except ModuleNotFoundError as error:
        missing = (error.name or "").split(".")[0]
        if missing not in _EXTRAS:
            raise
        raise UserError(f"task '{name}' needs {missing}, which is not installed: "
                        f"pip install 'mtasp[{_EXTRAS[missing]}]'") from None
    return getattr(module, _TASKS[name][which])


def make_task(name: str, **options: Any) -> GoalTask:
    """Build the task ``name`` with its constructor ``options``."""
    return _lookup(name, 1)(**options)


def task_spec(name: str, **options: Any) -> TaskSpec:
    """The static spec of task ``name`` (no simulator is built)."""
    return _lookup(name, 2)(**options)
