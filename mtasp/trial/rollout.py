"""What one teacher-student turn produces: the record both the in-process loop and the
Cogment trainer hand to the learner.

A :class:`Phase` holds one agent's trajectory as arrays (T actions, T+1 observations);
a :class:`Rollout` holds the phases of one turn plus its outcome. The learner derives
every reward from these (``mtasp.learning.rewards``), so nothing is guessed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from mtasp.roles import ROLES
from mtasp.tasks.base import StartState


@dataclass
class Phase:
    """One agent's trajectory: ``T`` actions and the ``T + 1`` observations around them.

    ``maps`` hold channels 0 and 1 (car, obstacles) bit-packed along the last axis,
    ``uint8[T + 1, packed_bytes]``; the goal channel is redrawn from ``desired_goal`` with
    the task's :class:`~mtasp.tasks.base.MapGrid` when needed. ``None`` for vector tasks.
    ``terminated`` is true when the phase ended by reaching its goal, ``truncated`` when it
    ran out of steps without doing so (kept apart all the way to the TD target).
    """

    vectors: np.ndarray                 # float32[T + 1, obs_dim]
    achieved_goals: np.ndarray          # float32[T + 1, goal_dim]
    actions: np.ndarray                 # float32[T, action_dim]
    maps: np.ndarray | None = None      # uint8[T + 1, packed_bytes] or None
    desired_goal: np.ndarray | None = None  # float32[goal_dim]; None for teachers
    terminated: bool = False
    truncated: bool = False
    policy_versions: np.ndarray | None = None  # int64[T]: the model version behind each action

    @property
    def steps(self) -> int:
        return len(self.actions)


@dataclass
class Rollout:
    """One turn of Algorithm 1 (or one eval / offline turn)."""

    episode: int
    teacher_index: int                  # -1 when no teacher played (eval, offline, no curriculum)
    start_state: StartState
    goal: np.ndarray                    # float32[goal_dim]
    goal_valid: bool
    invalid_reason: str = ""
    teacher: Phase | None = None
    student: Phase | None = None
    intern: Phase | None = None
    student_success: bool = False
    intern_success: bool = False


def without_maps(rollout: Rollout) -> Rollout:
    """``rollout`` with no maps in its phases (for learners that see the vector alone)."""
    phases = {name: dataclasses.replace(phase, maps=None)
              for name in ROLES
              if (phase := getattr(rollout, name)) is not None and phase.maps is not None}
    return dataclasses.replace(rollout, **phases) if phases else rollout
