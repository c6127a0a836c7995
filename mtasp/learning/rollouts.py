"""Playing turns in process: one action at a time (:class:`TurnPlayer`), or many turns in lockstep.

:class:`TurnPlayer` drives one :class:`~mtasp.trial.turn.TurnMachine` and records each
phase as it happens; ``mtasp.learning.loop.run_turn`` loops it with one policy call per
action. :func:`play_lockstep` steps a whole episode's turns together, each on its own
simulator: at every step the turns in a teacher phase share one stacked forward pass of
the N teachers (:class:`StackedPolicies`), those in a student phase one batched forward
of the student, those in an intern phase one of the intern; a finished turn drops out.

Every turn owns its exploration noise generator (its ``in-process-play`` stream), and a batched
forward pass computes each row as a batch of one would (to float rounding), so the
rollouts, rewards and transitions are those of the one-at-a-time loop for the same seeds
(``tests/learning/test_rollouts.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from mtasp.config.algorithm import CurriculumConfig
from mtasp.learning.maps import pack_map
from mtasp.learning.policy import Policy, batch_inputs, explore
from mtasp.learning.rewards import RewardTable
from mtasp.learning.stacked import policy_forward, stack_modules
from mtasp.seeding import generator
from mtasp.tasks.base import GoalTask, StartState, TaskObservation
from mtasp.trial.rollout import Phase, Rollout
from mtasp.trial.turn import Role, TurnConfig, TurnMachine, TurnOutcome


@dataclass
class _PhaseRecorder:
    """Observations and actions of one phase, as they happen."""

    observations: list[TaskObservation] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    versions: list[int] = field(default_factory=list)

    def build(self, desired_goal: np.ndarray | None, terminated: bool, truncated: bool) -> Phase:
        obs = self.observations
        return Phase(
            vectors=np.stack([o.vector for o in obs]).astype(np.float32),
            achieved_goals=np.stack([o.achieved_goal for o in obs]).astype(np.float32),
            actions=np.stack(self.actions).astype(np.float32), maps=_packed_maps(obs),
            desired_goal=None if desired_goal is None else np.asarray(desired_goal, np.float32).copy(),
            terminated=terminated, truncated=truncated,
            policy_versions=np.asarray(self.versions, dtype=np.int64))


def _packed_maps(observations: list[TaskObservation]) -> np.ndarray | None:
    """The phase's car and obstacle channels, packed; None for a vector task."""
    maps = [o.occupancy_map for o in observations]
    if maps[0] is None:
        return None
    present = [m[:2] for m in maps if m is not None]
    if len(present) != len(maps):
        raise ValueError("a phase's observations must all carry an occupancy map, or none")
    return pack_map(np.stack(present))


class TurnPlayer:
    """One turn on ``task``, fed one action at a time; each ended phase is kept in :attr:`phases`."""

    def __init__(self, task: GoalTask, turn: TurnConfig) -> None:
        self.machine = TurnMachine(task, turn)
        self.tick = self.machine.start()
        self._recorders: dict[Role, _PhaseRecorder] = {}
        self.phases: dict[Role, Phase] = {}

    @property
    def done(self) -> bool:
        return self.tick.done

    @property
    def role(self) -> Role:
        """Whose turn it is (the turn must not be over)."""
        if self.tick.role is None:
            raise RuntimeError("the turn is over: no one acts")
        return self.tick.role

    @property
    def outcome(self) -> TurnOutcome:
        return self.machine.outcome

    def advance(self, action: np.ndarray, version: int) -> None:
        """The acting role takes ``action`` (from a policy of that ``version``)."""
        role = self.role
        if role not in self._recorders:  # the first tick of its phase
            self._recorders[role] = _PhaseRecorder([self.tick.observation])
        self._recorders[role].actions.append(action)
        self._recorders[role].versions.append(version)
        tick = self.machine.step(action)
        if tick.ended is not None:
            ended = tick.ended
            self._recorders[ended.role].observations.append(ended.observation)
            goal = None if ended.role == "teacher" else self.machine.outcome.goal
            recorder = self._recorders[ended.role]
            self.phases[ended.role] = recorder.build(goal, ended.terminated, ended.truncated)
        else:
            self._recorders[role].observations.append(tick.observation)
        self.tick = tick


def training_turn(task: GoalTask, with_teacher: bool, learners: tuple[Role, ...],
                  curriculum: CurriculumConfig, seed: int, teacher_index: int,
                  given: tuple[StartState, np.ndarray] | None = None) -> tuple[TurnConfig, int]:
    """The turn of one training rollout, and its teacher index (-1: no teacher).

    Without a teacher: the ``given`` (s0, goal) of a recorded one, or (no curriculum) s0
    from ``task.reset(seed)`` and a random goal from the turn's own ``goal`` stream
    (``mtasp.seeding``: independent of s0 and of the exploration noise).
    """
    steps = curriculum.teacher_steps, curriculum.student_steps
    rewards = RewardTable.from_config(curriculum, task.spec)
    if with_teacher:
        return TurnConfig("train", seed, *steps, learners=learners, rewards=rewards,
                          teacher_index=teacher_index), teacher_index
    start, goal = given if given is not None else (task.reset(seed),
                                                  task.sample_random_goal(generator(seed, "goal")))
    return TurnConfig("offline", seed, *steps, learners=learners, rewards=rewards, given_start_state=start,
                      given_goal=goal), -1


def to_rollout(outcome: TurnOutcome, phases: dict[Role, Phase], teacher_index: int, episode: int) -> Rollout:
    """A played turn as the :class:`Rollout` the learner consumes."""
    return Rollout(
        episode=episode, teacher_index=teacher_index, start_state=outcome.start_state,
        goal=outcome.require_goal(), goal_valid=outcome.goal_valid, invalid_reason=outcome.invalid_reason,
        teacher=phases.get("teacher"), student=phases.get("student"), intern=phases.get("intern"),
        student_success=outcome.success.get("student", False),
        intern_success=outcome.success.get("intern", False))


# --------------------------------------------------------------------------- lockstep


class StackedPolicies:
    """N policies of one architecture (the teachers), run as one stacked forward pass."""

    def __init__(self, policies: list[Policy]) -> None:
        self.policies = policies
        self.template = policies[0].net
        self.stack, _ = stack_modules([p.net for p in policies], trainable=False)

    @torch.no_grad()
    def act(self, observations: list[TaskObservation], which: list[int], explore_sigma: float,
            rngs: list[np.random.Generator]) -> np.ndarray:
        """Row i acted on by policy ``which[i]``; the rows of each policy padded to one length."""
        first = self.policies[0]
        vector, maps = batch_inputs(first.spec, first.role, observations, first.block)
        which_arr = np.asarray(which)
        slots = [np.flatnonzero(which_arr == k) for k in range(len(self.policies))]
        rows = max(len(s) for s in slots)
        out = policy_forward(self.template, self.stack, _by_policy(vector, slots, rows),
                             None if maps is None else _by_policy(maps, slots, rows)).numpy()
        actions = np.empty((len(observations), out.shape[-1]), out.dtype)
        for k, slot in enumerate(slots):
            actions[slot] = out[k, :len(slot)]
        return explore(actions, explore_sigma, rngs, first.scaler)


def _by_policy(rows: torch.Tensor, slots: list[np.ndarray], length: int) -> torch.Tensor:
    """``rows`` regrouped ``[N, length, ...]``: policy k's rows first, zeros after."""
    out = rows.new_zeros((len(slots), length, *rows.shape[1:]))
    for k, slot in enumerate(slots):
        out[k, :len(slot)] = rows[slot]
    return out


def _teacher_of(lane: Lane) -> str:
    if lane.teacher is None:
        raise ValueError("a lane without a teacher cannot be in a teacher phase")
    return lane.teacher


@dataclass
class Lane:
    """One rollout of a lockstep batch: its turn, its noise generator, whose goal it is."""

    player: TurnPlayer
    rng: np.random.Generator
    teacher_index: int
    teacher: str | None          # the teacher agent's name; None without a teacher


def play_lockstep(lanes: list[Lane], policies: dict[str, Policy], teachers: StackedPolicies | None,
                  teacher_names: list[str], explore_sigma: float) -> int:
    """Step every lane until its turn is over; one forward pass per role per step. Returns the steps."""
    active, steps = [lane for lane in lanes if not lane.player.done], 0
    while active:
        by_role: dict[Role, list[Lane]] = {}
        for lane in active:
            by_role.setdefault(lane.player.role, []).append(lane)
        for role, group in by_role.items():  # grouped first: a lane acts once per step
            observations = [lane.player.tick.observation for lane in group]
            rngs = [lane.rng for lane in group]
            if role == "teacher":
                names = [_teacher_of(lane) for lane in group]
                if teachers is None:
                    raise ValueError("lanes in a teacher phase need the stacked teachers")
                actions = teachers.act(observations, [teacher_names.index(n) for n in names], explore_sigma,
                                       rngs)
                versions = [policies[name].version for name in names]
            else:
                actions = policies[role].act_batch(observations, explore_sigma, rngs)
                versions = [policies[role].version] * len(group)
            for lane, action, version in zip(group, actions, versions, strict=True):
                lane.player.advance(action, version)
        steps += 1
        active = [lane for lane in active if not lane.player.done]
    return steps
