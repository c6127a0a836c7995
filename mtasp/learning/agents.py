"""One learning agent (its TD3 learner and its replay buffer), and phases -> transitions.

Transitions are built from a :class:`~mtasp.trial.rollout.Phase` with every reward derived here,
from the goals (``mtasp.learning.rewards``):

* :func:`teacher_transitions`: R_T on the teacher's last step only, which is terminal;
  the teacher's goal-setting game is over once it has set its goal (there is no state
  after it to bootstrap from).
* :func:`goal_transitions`: a goal-conditioned attempt at ``goal``, rewarded where the
  achieved goal reaches it and cut at the first such step (which is terminal, as in the
  student's own episodes). The student's attempts, the intern's, the teacher's
  demonstrations relabelled with its own goal, and "final" hindsight all use it.
* :func:`future_hindsight`: HER's "future" relabelling (an option, off by default).
"""

from __future__ import annotations

import numpy as np
import torch

from mtasp.config.algorithm import MTASPConfig
from mtasp.learning.maps import (
    block_or,
    pool_packed,
    pooled_field,
    pooled_goal_disks,
    unpack_map,
    unpack_pooled,
    with_goal_channel,
)
from mtasp.learning.networks import ActionScaler, is_goal_conditioned, make_networks, map_block
from mtasp.learning.replay import MAP_FIELDS, ReplayBuffer, Transitions, transition_fields
from mtasp.learning.rewards import RewardTable, SuccessFn
from mtasp.learning.td3 import TD3, TensorBatch
from mtasp.tasks.base import TaskSpec
from mtasp.trial.rollout import Phase


def _phase_transitions(phase: Phase, index: np.ndarray, scaler: ActionScaler, teacher: int,
                       goals: np.ndarray | None, pooled_maps: np.ndarray | None) -> Transitions:
    """The fields every transition has, for the steps ``index`` of ``phase``; with ``pooled_maps``
    (:meth:`Agent.pool_phase_maps` of the phase), the pooled maps in place of the full ones."""
    out = {
        "vector": phase.vectors[index],
        "next_vector": phase.vectors[index + 1],
        "action": scaler.to_normalised(phase.actions[index]),
        "teacher": np.full(len(index), teacher, dtype=np.int16),
    }
    if goals is not None:
        out["goal"] = np.asarray(goals, dtype=np.float32)
    if pooled_maps is not None:
        out[pooled_field("map")], out[pooled_field("next_map")] = pooled_maps[index], pooled_maps[index + 1]
    elif phase.maps is not None:
        out["map"], out["next_map"] = phase.maps[index], phase.maps[index + 1]
    return out


def teacher_transitions(phase: Phase, reward: float, scaler: ActionScaler, teacher: int,
                        pooled_maps: np.ndarray | None = None) -> Transitions:
    """A teacher's phase: 0 reward until the last step, which gets R_T and is terminal."""
    steps = phase.steps
    out = _phase_transitions(phase, np.arange(steps), scaler, teacher, None, pooled_maps)
    out["reward"] = np.zeros(steps, np.float32)
    out["reward"][-1] = reward
    out["terminated"] = np.zeros(steps, bool)
    out["terminated"][-1] = True
    out["truncated"] = np.zeros(steps, bool)
    out["truncated"][-1] = phase.truncated  # recorded; termination wins in the TD target
    return out


def goal_transitions(phase: Phase, goal: np.ndarray, success_fn: SuccessFn, rewards: RewardTable,
                     scaler: ActionScaler, teacher: int,
                     pooled_maps: np.ndarray | None = None) -> Transitions:
    """``phase`` as an attempt at ``goal``, cut at the first step that reaches it.

    The cut makes a relabelled trajectory look like an episode of the student's own: it
    would have ended there. An attempt that never reaches the goal ends truncated.
    """
    goal = np.asarray(goal, dtype=np.float32)
    success = np.asarray(success_fn(phase.achieved_goals[1:], goal[None]), dtype=bool)
    steps = int(np.argmax(success)) + 1 if success.any() else phase.steps
    index = np.arange(steps)
    out = _phase_transitions(phase, index, scaler, teacher, np.repeat(goal[None], steps, axis=0), pooled_maps)
    out["reward"] = rewards.steps(success[:steps])
    out["terminated"] = success[:steps].copy()
    out["truncated"] = np.zeros(steps, bool)
    out["truncated"][-1] = not success[steps - 1]
    return out


def future_hindsight(phase: Phase, success_fn: SuccessFn, rewards: RewardTable, scaler: ActionScaler,
                     teacher: int, copies: int, rng: np.random.Generator,
                     pooled_maps: np.ndarray | None = None) -> Transitions:
    """HER "future": each step relabelled ``copies`` times with a goal achieved later on."""
    steps = phase.steps
    index = np.repeat(np.arange(steps), copies)
    future = rng.integers(index + 1, steps + 1)  # an achieved goal after the step, up to the end
    goals = phase.achieved_goals[future]
    success = np.asarray(success_fn(phase.achieved_goals[index + 1], goals), dtype=bool)
    out = _phase_transitions(phase, index, scaler, teacher, goals, pooled_maps)
    out["reward"] = rewards.steps(success)
    out["terminated"] = success
    out["truncated"] = np.zeros(len(index), bool)
    return out


def concat(batches: list[Transitions]) -> Transitions:
    return {key: np.concatenate([b[key] for b in batches]) for key in batches[0]}


class Agent:
    """One learning agent: TD3 on its own networks, fed from its own replay buffer."""

    def __init__(self, name: str, role: str, spec: TaskSpec, config: MTASPConfig,
                 rng: np.random.Generator, generator: torch.Generator) -> None:
        self.name, self.role, self.spec = name, role, spec
        self.device = torch.device(config.device)
        policy, critic = make_networks(spec, role, config.network)
        self.td3 = TD3(policy.to(self.device), critic.to(self.device), config.td3, generator)
        self.goal_conditioned = is_goal_conditioned(role)
        self.block = map_block(config.network)
        self.buffer = ReplayBuffer(transition_fields(spec, self.goal_conditioned, self.block),
                                   config.buffer.capacity, rng)
        self.version = 0  # bumped by the learner after each round of updates

    def add(self, transitions: Transitions) -> None:
        """Store transitions and fold their vector inputs into the input statistics."""
        if len(transitions["reward"]) == 0:
            return
        self.buffer.add(self.stored_form(transitions))
        inputs = self.vector_input(transitions["vector"], transitions.get("goal"))
        for network in self.td3.networks().values():
            network.encoder.normalizer.update(inputs)

    def pool_phase_maps(self, phase: Phase) -> np.ndarray | None:
        """The pooled map of each of ``phase``'s states (None when the encoder does not pool).

        Pooled once per phase and indexed by the transition builders: a student's attempt with
        4 hindsight copies holds each state's map 10 times (as ``map`` and ``next_map``)."""
        if self.block == 1 or phase.maps is None:
            return None
        return pool_packed(self.spec, self.block, phase.maps)

    def stored_form(self, transitions: Transitions) -> Transitions:
        """What a buffer of this agent's keeps of ``transitions``: with a pooling encoder, the pooled
        maps in place of the full ones (transitions built with :meth:`pool_phase_maps` have them)."""
        if self.block == 1 or "map" not in transitions:
            return transitions
        pooled = {pooled_field(k): pool_packed(self.spec, self.block, transitions[k]) for k in MAP_FIELDS}
        return {**{k: v for k, v in transitions.items() if k not in MAP_FIELDS}, **pooled}

    def vector_input(self, vector: np.ndarray, goal: np.ndarray | None) -> torch.Tensor:
        parts = [vector]
        if self.goal_conditioned:
            if goal is None:
                raise ValueError(f"agent {self.name} ({self.role}) is goal-conditioned: "
                                 "its inputs need goals")
            parts.append(goal)
        return torch.from_numpy(np.concatenate(parts, axis=1)).to(self.device)

    def map_inputs(self, data: Transitions, keys: tuple[str, ...],
                   goal: np.ndarray | None) -> list[torch.Tensor | None]:
        """Stored maps ``data[key]`` -> the encoder's pooled float maps, one per key.

        Reads the pooled cache when there is one; the goal channel is drawn once for all keys
        (a state and its next state share the goal). None for vector tasks.
        """
        if "map" not in data and pooled_field("map") not in data:
            return [None] * len(keys)
        goal = goal if self.goal_conditioned else None
        disks = None if goal is None else pooled_goal_disks(self.spec.require_map_grid(), goal, self.block)
        out: list[torch.Tensor | None] = []
        for key in keys:
            if pooled_field(key) in data:
                pooled = unpack_pooled(self.spec, self.block, data[pooled_field(key)])
            else:
                pooled = block_or(unpack_map(data[key], self.spec.map_size()), self.block)
            maps = with_goal_channel(self.spec, self.block, pooled, goal, disks)
            out.append(torch.from_numpy(maps).to(self.device, torch.float32))
        return out

    def to_batch(self, data: Transitions) -> TensorBatch:
        goal = data.get("goal")

        def tensor(key: str, dtype: torch.dtype = torch.float32) -> torch.Tensor:
            return torch.from_numpy(data[key]).to(self.device, dtype)

        maps, next_maps = self.map_inputs(data, ("map", "next_map"), goal)
        return TensorBatch(
            vector=self.vector_input(data["vector"], goal), maps=maps,
            action=tensor("action"), reward=tensor("reward"),
            next_vector=self.vector_input(data["next_vector"], goal), next_maps=next_maps,
            terminated=tensor("terminated"), truncated=tensor("truncated"))
