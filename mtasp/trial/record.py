"""Trial samples -> :class:`~mtasp.trial.rollout.Rollout`: how the trainer rebuilds a turn.

The trainer sees a trial only as its datalog samples: per tick, the observation every
actor received and the actions they answered with. :class:`TrialRecorder` takes them one
by one (already decoded from the SDK's ``LogSample``, see :meth:`TrialRecorder.add`) and
rebuilds each phase's trajectory:

* a tick whose observation announces role R's phase, with R's action, adds one
  (state, action) pair to R's phase;
* the ``ended`` field of the next observation closes R's phase with its last state;
* the final observation's ``outcome`` says what happened (goal, validity, success, steps).

It checks what it rebuilds against the outcome (step counts, contiguous step indices), so
a lost or duplicated sample is an error naming the trial, never a silently wrong rollout.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import numpy as np

from mtasp.spec import pb
from mtasp.tasks.base import TaskSpec
from mtasp.trial import codec
from mtasp.trial.rollout import Phase, Rollout
from mtasp.trial.turn import Role, TurnOutcome


class RecordError(ValueError):
    """A trial's samples do not make a consistent turn."""


@dataclass
class _PhaseBuilder:
    vectors: list[np.ndarray] = field(default_factory=list)
    achieved: list[np.ndarray] = field(default_factory=list)
    maps: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    versions: list[int] = field(default_factory=list)
    terminated: bool = False
    truncated: bool = False
    closed: bool = False

    def add_state(self, state: pb.State, spec: TaskSpec) -> None:
        observation = codec.decode_state(state, spec, None)
        self.vectors.append(observation.vector)
        self.achieved.append(observation.achieved_goal)
        packed = codec.packed_map_of(state, spec)
        if packed is not None:
            self.maps.append(packed)

    def build(self, desired_goal: np.ndarray | None) -> Phase:
        return Phase(
            vectors=np.stack(self.vectors), achieved_goals=np.stack(self.achieved),
            actions=np.stack(self.actions).astype(np.float32),
            maps=np.stack(self.maps) if self.maps else None,
            desired_goal=None if desired_goal is None else desired_goal.copy(),
            terminated=self.terminated, truncated=self.truncated,
            policy_versions=np.asarray(self.versions, dtype=np.int64),
        )


@dataclass(frozen=True)
class TrialRecord:
    """A finished trial as the trainer sees it."""

    trial_id: str
    mode: str
    episode: int
    trial_index: int
    episode_trials: int
    agent: str                           # eval: the agent evaluated; train: "student"
    samples: int
    outcome: TurnOutcome | None          # None when the trial failed before reporting one
    rollout: Rollout | None              # None for a failed trial
    error: str = ""
    policy_versions: dict[str, int] = field(default_factory=dict)  # role -> version of its actions

    @property
    def env_steps(self) -> int:
        return sum(self.outcome.steps.values()) if self.outcome is not None else 0

    def require_outcome(self) -> TurnOutcome:
        """The outcome of a completed trial; :class:`RecordError` for a failed one (check ``error`` first)."""
        if self.outcome is None:
            raise RecordError(f"trial {self.trial_id} failed, it has no outcome: {self.error}")
        return self.outcome

    def require_rollout(self) -> Rollout:
        """The rollout of a completed trial; :class:`RecordError` for a failed one (check ``error`` first)."""
        if self.rollout is None:
            raise RecordError(f"trial {self.trial_id} failed, it has no rollout: {self.error}")
        return self.rollout


class TrialRecorder:
    """Accumulates one trial's samples (:meth:`add`) and rebuilds it (:meth:`finish`).

    ``roles`` limits the rebuild to those phases: the trainer skips a client intern's (it
    learns in its own process), a live intern skips everyone else's (it only knows its own
    actions).
    """

    def __init__(self, trial_id: str, spec: TaskSpec, config: pb.TrialConfig,
                 roles: tuple[Role, ...] | None = None) -> None:
        self.trial_id = trial_id
        self.spec = spec
        self.config = config
        self.roles = roles  # the phases to rebuild (None: all); others' ticks are skipped
        self.samples = 0
        self._phases: dict[Role, _PhaseBuilder] = {}
        self._current: Role | None = None
        self._outcome: pb.TrialOutcome | None = None

    def add(self, observation: pb.Observation | None, actions: dict[str, pb.Action]) -> None:
        """One sample: the tick's observation (if any) and each role's action (if any)."""
        self.samples += 1
        if observation is None:
            return
        if observation.HasField("ended") and self._tracks(codec.PHASE_TO_ROLE.get(observation.ended.phase)):
            self._close(observation.ended)
        if observation.HasField("outcome"):
            self._outcome = observation.outcome
        role = codec.message_role(observation)
        if role is None or not self._tracks(role):
            return
        builder = self._phases.setdefault(role, _PhaseBuilder())
        if builder.closed:
            raise RecordError(f"trial {self.trial_id}: the {role} phase started twice")
        if observation.step != len(builder.actions):
            raise RecordError(f"trial {self.trial_id}: {role} step {observation.step} after "
                              f"{len(builder.actions)} actions (a sample was lost or repeated)")
        self._current = role
        action = actions.get(role)
        if action is None:
            raise RecordError(f"trial {self.trial_id}: no {role} action at {role} step {observation.step}")
        builder.add_state(observation.state, self.spec)
        builder.actions.append(codec.decode_action(action, self.spec))
        builder.versions.append(action.policy_version)

    def _tracks(self, role: Role | None) -> bool:
        return self.roles is None or role in self.roles

    def _close(self, ended: pb.PhaseEnd) -> None:
        role = codec.PHASE_TO_ROLE.get(ended.phase)
        builder = None if role is None else self._phases.get(role)
        if builder is None or builder.closed or role != self._current:
            raise RecordError(f"trial {self.trial_id}: end of a {role} phase that was not running")
        builder.add_state(ended.state, self.spec)
        builder.terminated, builder.truncated, builder.closed = ended.terminated, ended.truncated, True

    def finish(self) -> TrialRecord:
        """The :class:`TrialRecord`; a trial without a complete outcome is a failed one."""
        config = self.config
        record = partial(TrialRecord, trial_id=self.trial_id, mode=codec.PB_TO_MODE.get(config.mode, "train"),
                         episode=config.episode, trial_index=config.trial_index,
                         episode_trials=config.episode_trials, agent=config.agent or "student",
                         samples=self.samples)
        if self._outcome is None:
            return record(outcome=None, rollout=None,
                          error="the trial ended without an outcome (the environment failed or the "
                                "trial was terminated)")
        if not self._outcome.complete:
            return record(outcome=None, rollout=None,
                          error=self._outcome.error or "the trial reported an incomplete outcome")
        outcome = codec.decode_outcome(self._outcome, self.spec)
        if outcome.goal is None:  # every complete turn has one: the teacher's, or eval's / offline's
            raise RecordError(f"trial {self.trial_id}: the outcome is complete but has no goal")
        phases = {role: self._checked_phase(role, outcome) for role in self._phases}
        rollout = Rollout(
            episode=config.episode, teacher_index=outcome.teacher_index, start_state=outcome.start_state,
            goal=outcome.goal, goal_valid=outcome.goal_valid, invalid_reason=outcome.invalid_reason,
            teacher=phases.get("teacher"), student=phases.get("student"), intern=phases.get("intern"),
            student_success=outcome.success.get("student", False),
            intern_success=outcome.success.get("intern", False),
        )
        versions: dict[str, int] = {role: int(builder.versions[0]) for role, builder in self._phases.items()}
        return record(outcome=outcome, rollout=rollout, policy_versions=versions)

    def _checked_phase(self, role: Role, outcome: TurnOutcome) -> Phase:
        builder = self._phases[role]
        if not builder.closed:
            raise RecordError(f"trial {self.trial_id}: the {role} phase never ended")
        if len(builder.actions) != outcome.steps.get(role):
            raise RecordError(f"trial {self.trial_id}: {len(builder.actions)} {role} actions in the samples, "
                              f"the outcome says {outcome.steps.get(role)}")
        return builder.build(None if role == "teacher" else outcome.goal)
