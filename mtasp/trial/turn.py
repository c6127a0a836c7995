"""One teacher-student turn as a plain state machine, with no Cogment in sight.

The Cogment environment service (``environment/``) drives a :class:`TurnMachine` one
action at a time; tests drive it directly. A turn runs these phases on one task:

* ``train``: 1. the teacher acts from s0 for ``teacher_steps`` steps with no goal set;
  2. its final achieved goal ``g`` is checked with ``task.goal_validity``; 3. if ``g`` is
  valid, the task is restored to s0 and the student acts towards ``g`` until it succeeds or
  ``student_steps`` run out; 4. if an intern plays, the same again for the intern.
* ``eval``: s0, then a random valid goal from ``task.sample_random_goal``; the student only.
  The turn's ``seed`` is its start state's seed (``task.reset(seed)``); the goal comes from
  the turn's own ``goal`` stream (:mod:`mtasp.seeding`), so it is independent of s0 (drawing
  it from ``default_rng(seed)`` replayed the layout's own draws: on the racetrack 70% of the
  goals fell within 1 m of the spawn point).
* ``offline``: a given s0 and goal (an offline run's recorded goals, or the in-process
  no-curriculum baseline's random ones); no teacher; the learners (student and/or intern) play.

Each phase ends with a :class:`PhaseEnd` that holds its last state (the ``T+1``-th
observation, which no one acts on), so a consumer that sees only the ticks can rebuild
every trajectory. The :class:`TurnOutcome` records what happened (goal, validity,
success and steps per phase) and the rewards R_T, R_S and the intern's
(:class:`~mtasp.learning.rewards.RewardTable`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from mtasp.learning.rewards import RewardTable
from mtasp.roles import LEARNERS, Role
from mtasp.seeding import generator
from mtasp.tasks.base import GoalTask, GoalValidity, StartState, TaskObservation, check_goal

Mode = Literal["train", "eval", "offline"]


@dataclass(frozen=True)
class TurnConfig:
    """What one turn does. ``learners`` are the goal-conditioned roles that play, in order."""

    mode: Mode
    seed: int
    teacher_steps: int
    student_steps: int
    learners: tuple[Role, ...] = ("student",)
    rewards: RewardTable = field(default_factory=lambda: RewardTable(alpha=1.0, beta=1.0, gamma=2.0))
    teacher_index: int = 0
    given_start_state: StartState | None = None
    given_goal: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("train", "eval", "offline"):
            raise ValueError(f"mode: expected train, eval or offline, got {self.mode!r}")
        if self.teacher_steps < 1 and self.mode == "train":
            raise ValueError(f"teacher_steps: must be >= 1, got {self.teacher_steps}")
        if self.student_steps < 1:
            raise ValueError(f"student_steps: must be >= 1, got {self.student_steps}")
        unknown = [role for role in self.learners if role not in LEARNERS]
        if unknown or not self.learners or len(set(self.learners)) != len(self.learners):
            raise ValueError(f"learners: expected distinct roles among {LEARNERS}, got {self.learners}")
        if self.mode == "train" and "student" not in self.learners:
            raise ValueError("train turns need the student (the teacher's reward depends on it)")
        if self.mode == "eval" and self.learners != ("student",):
            raise ValueError("eval turns have the student alone")
        if self.mode == "offline":
            self.given_inputs()

    def given_inputs(self) -> tuple[StartState, np.ndarray]:
        """The given s0 and goal that an offline turn plays from."""
        if self.given_start_state is None or self.given_goal is None:
            raise ValueError("offline turns need given_start_state and given_goal")
        return self.given_start_state, self.given_goal


@dataclass(frozen=True)
class PhaseEnd:
    """How a phase ended: its last observation, and whether it reached its goal."""

    role: Role
    observation: TaskObservation
    terminated: bool
    truncated: bool


@dataclass(frozen=True)
class Tick:
    """What the environment shows after a start or a step.

    ``role`` is whose turn it is (``None`` once the turn is over); ``step`` counts that
    phase's actions so far; ``ended`` is set right after a phase ended.
    """

    role: Role | None
    step: int
    observation: TaskObservation
    ended: PhaseEnd | None = None

    @property
    def done(self) -> bool:
        return self.role is None


@dataclass
class TurnOutcome:
    """What happened in one turn; the trainer computes nothing it cannot read here."""

    mode: Mode
    teacher_index: int
    start_state: StartState
    learners: tuple[Role, ...] = ()
    goal: np.ndarray | None = None
    goal_valid: bool = False
    invalid_reason: str = ""
    steps: dict[str, int] = field(default_factory=dict)          # role -> actions taken
    attempted: dict[str, bool] = field(default_factory=dict)     # learner role -> it played
    success: dict[str, bool] = field(default_factory=dict)       # learner role -> it reached g
    rewards: dict[str, float] = field(default_factory=dict)      # role that played -> its reward

    def require_goal(self) -> np.ndarray:
        """The turn's goal, which every turn has once its goal is set (after the teacher, or at start)."""
        if self.goal is None:
            raise RuntimeError("the turn has no goal yet")
        return self.goal


class TurnMachine:
    """Runs one turn on ``task``, one action at a time (:meth:`start`, then :meth:`step`)."""

    def __init__(self, task: GoalTask, config: TurnConfig) -> None:
        self.task = task
        self.config = config
        self._phases: list[Role] = []
        self._role: Role | None = None
        self._step = 0
        self._goal: np.ndarray | None = None
        self._outcome: TurnOutcome | None = None

    # ------------------------------------------------------------------ public

    @property
    def outcome(self) -> TurnOutcome:
        """What happened so far (complete once a tick is ``done``); there is none before :meth:`start`."""
        if self._outcome is None:
            raise RuntimeError("the turn has not started: call start() first")
        return self._outcome

    def start(self) -> Tick:
        """Set up s0 (and the goal where it is known) and return the first tick."""
        if self._outcome is not None:
            raise RuntimeError("a TurnMachine runs one turn; build a new one")
        config = self.config
        if config.mode == "offline":
            s0 = config.given_inputs()[0]
            self.task.restore(s0)
        else:
            s0 = self.task.reset(config.seed)
        teacher_index = config.teacher_index if config.mode == "train" else -1
        self._outcome = TurnOutcome(config.mode, teacher_index, s0, learners=config.learners)
        if config.mode == "train":
            self._phases = ["teacher", *config.learners]
            return self._begin("teacher")
        if config.mode == "eval":
            goal = self.task.sample_random_goal(generator(config.seed, "goal"))
        else:
            goal = config.given_inputs()[1]
        self._set_goal(check_goal(goal, self.task.spec.goal), self.task.goal_validity(goal))
        self._phases = list(config.learners)
        return self._begin(self._phases[0], restore=False)

    def step(self, action: np.ndarray) -> Tick:
        """Apply the acting role's action and return the next tick."""
        if self._role is None:
            raise RuntimeError("the turn is over (or was never started)")
        observation = self.task.step(action)
        self._step += 1
        role = self._role
        if role == "teacher":
            if self._step < self.config.teacher_steps:
                return Tick(role, self._step, observation)
            goal = self.task.achieved_goal()
            self._set_goal(goal, self.task.goal_validity(goal))
            ended = PhaseEnd(role, observation, terminated=False, truncated=True)
            return self._next_phase(ended)
        reached = bool(self.task.is_success(observation.achieved_goal, self._learner_goal()))
        if not reached and self._step < self.config.student_steps:
            return Tick(role, self._step, observation)
        self.outcome.success[role] = reached
        ended = PhaseEnd(role, observation, terminated=reached, truncated=not reached)
        return self._next_phase(ended)

    def leave(self, role: Role) -> Tick | None:
        """An optional learner (the intern, never the student) leaves the turn.

        Its phase is dropped if it has not begun (it is then not ``attempted``). If it is
        the acting role, its phase ends now, truncated and unsuccessful, and the next tick
        is returned (the turn goes on, or ends); otherwise ``None``.
        """
        if role == "student" or role not in self.config.learners:
            raise ValueError(f"only an optional learner can leave a turn, not {role!r}")
        if self._role == role:
            self.outcome.success[role] = False
            ended = PhaseEnd(role, self.task.observe(), terminated=False, truncated=True)
            return self._next_phase(ended)
        if role in self._phases:
            self._phases.remove(role)
        return None

    # ------------------------------------------------------------------ phases

    def _learner_goal(self) -> np.ndarray:
        if self._goal is None:  # _begin gives every learner phase the goal set before it
            raise RuntimeError("a learner phase is running without a goal")
        return self._goal

    def _set_goal(self, goal: np.ndarray, validity: GoalValidity) -> None:
        self._goal = np.asarray(goal, dtype=np.float32)
        self.outcome.goal = self._goal.copy()
        self.outcome.goal_valid = bool(validity.valid)
        self.outcome.invalid_reason = validity.reason

    def _begin(self, role: Role, restore: bool = True) -> Tick:
        """Start ``role``'s phase from s0 (``restore`` puts s0 back after a previous phase)."""
        if restore and role != "teacher":
            self.task.restore(self.outcome.start_state)
        self.task.set_goal(None if role == "teacher" else self._goal)
        self._role, self._step = role, 0
        if role != "teacher":
            self.outcome.attempted[role] = True
        return Tick(role, 0, self.task.observe())

    def _next_phase(self, ended: PhaseEnd) -> Tick:
        outcome = self.outcome
        outcome.steps[ended.role] = self._step
        self._phases.pop(0)
        # An invalid goal skips every learner phase (step 3 of the turn).
        if self._phases and outcome.goal_valid:
            tick = self._begin(self._phases[0])
            return Tick(tick.role, 0, tick.observation, ended)
        self._finish()
        return Tick(None, self._step, ended.observation, ended)

    def _finish(self) -> None:
        outcome, rewards = self.outcome, self.config.rewards
        self._role = None
        for role in self.config.learners:
            outcome.attempted.setdefault(role, False)
            outcome.success.setdefault(role, False)
            outcome.steps.setdefault(role, 0)
            if outcome.attempted[role]:
                outcome.rewards[role] = rewards.student(outcome.success[role])
        if self.config.mode == "train":
            outcome.rewards["teacher"] = rewards.teacher(outcome.goal_valid, outcome.success["student"])
