"""Scripted oracles: the best a policy can do on a task's evaluation goals (the ceiling row of a table).

* FetchReach: :class:`ReachOracle`, a proportional controller that moves the gripper straight
  at the goal (the arm's mocap follows position deltas, so the task is a point-mass reach).
* Driving: :class:`mtasp.tasks.driving.oracle.OracleDriver`, grid A* over the occupancy map
  plus pure pursuit.

:func:`make_oracle` picks the task's oracle; each acts like a :class:`~mtasp.learning.policy.Policy`
(the same ``act`` signature, ``version`` 0) and ignores exploration noise.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from mtasp.errors import UserError
from mtasp.tasks.catalog import DRIVING_TASKS

if TYPE_CHECKING:
    from mtasp.learning.policy import Actor
    from mtasp.tasks.base import GoalTask, TaskObservation

# gymnasium-robotics' Fetch envs scale a position action of 1.0 to a 5 cm mocap move per step.
FETCH_STEP_M = 0.05


class ReachOracle:
    """Drive the gripper at the goal: ``clip((goal - gripper) / 5 cm, -1, 1)``, fingers still.

    Full speed until the last step, then exactly the remaining distance: the mocap's target lands
    on the goal, and the gripper settles there within the task's 5 cm success radius.
    """

    version = 0

    def act(self, observation: TaskObservation, explore_sigma: float = 0.0,
            rng: np.random.Generator | None = None) -> np.ndarray:
        if observation.desired_goal is None:
            raise ValueError("the reach oracle needs a goal (it plays the student's seat)")
        delta = (observation.desired_goal.astype(np.float64) - observation.achieved_goal) / FETCH_STEP_M
        return np.append(np.clip(delta, -1.0, 1.0), 0.0).astype(np.float32)


def make_oracle(task: GoalTask) -> Actor:
    """The scripted oracle of ``task``; a clear error for a task that has none."""
    if task.spec.name in DRIVING_TASKS:
        from mtasp.tasks.driving.oracle import OracleDriver  # needs PyBullet: imported only here

        return OracleDriver(task)
    if task.spec.name == "fetch-reach":  # the achieved goal is the gripper itself (not an object)
        return ReachOracle()
    raise UserError(f"task '{task.spec.name}' has no scripted oracle (driving tasks and fetch-reach do)")
