"""The roles of a turn, defined once: who acts, and which of them learn to reach goals.

A **teacher** sets a goal from s0 (no goal of its own); the **student** then tries to reach
it with the teacher's demonstration, and the **intern** (optional, the paper's R3) tries
without one. The goal-conditioned roles are the *learners* of a turn.
"""

from __future__ import annotations

from typing import Literal, get_args

Role = Literal["teacher", "student", "intern"]
ROLES: tuple[Role, ...] = get_args(Role)
LEARNERS: tuple[Role, ...] = tuple(role for role in ROLES if role != "teacher")


def teacher_name(index: int) -> str:
    """The agent name of teacher ``index`` (0-based): its learner, model and actor name."""
    return f"teacher/{index}"


def learners(with_intern: bool) -> tuple[Role, ...]:
    """The learners of a turn: the student, then the intern if it plays."""
    return LEARNERS if with_intern else ("student",)
