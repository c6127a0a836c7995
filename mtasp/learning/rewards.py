"""The paper's rewards, as pure functions of a rollout's outcome.

.. code-block:: text

    R_T = -alpha  if g is valid and the student reaches g
          +alpha  if g is valid and the student does not reach g
          -gamma  if g is invalid (the student does not attempt it)
    R_S = +beta   if the student reaches g, else 0

with alpha, beta, gamma > 0 and gamma > alpha. The student's per-step reward is the task's
sparse success reward, so R_S is paid on the step that reaches g (and ends the attempt);
``beta`` defaults to ``spec.success_reward`` so that the two are the same number (+5 for
driving, +1 for FetchReach). The teacher's R_T is paid on its last step only.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mtasp.config.algorithm import CurriculumConfig
from mtasp.tasks.base import TaskSpec

SuccessFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""Vectorised ``is_success(achieved_goals, desired_goals) -> bool[...]`` of a task."""


@dataclass(frozen=True)
class RewardTable:
    """alpha, beta, gamma of one run (beta resolved against the task's success reward)."""

    alpha: float
    beta: float
    gamma: float

    @classmethod
    def from_config(cls, config: CurriculumConfig, spec: TaskSpec) -> RewardTable:
        beta = spec.success_reward if config.beta is None else config.beta
        return cls(alpha=config.alpha, beta=beta, gamma=config.gamma)

    def teacher(self, goal_valid: bool, student_success: bool) -> float:
        """R_T of one goal."""
        if not goal_valid:
            return -self.gamma
        return -self.alpha if student_success else self.alpha

    def student(self, student_success: bool) -> float:
        """R_S of one attempt."""
        return self.beta if student_success else 0.0

    def steps(self, success: np.ndarray) -> np.ndarray:
        """Per-step goal rewards: beta where the step reaches the goal, else 0 (float32)."""
        return np.where(success, self.beta, 0.0).astype(np.float32)


def make_success_fn(spec: TaskSpec) -> SuccessFn:
    """The task's own vectorised ``is_success``.

    The spec carries no success tolerance, so this builds the task once (no rollouts) and
    keeps its ``is_success``; a learner without a simulator installed passes its own
    function instead.
    """
    from mtasp.tasks.catalog import make_task

    return make_task(spec.name).is_success
