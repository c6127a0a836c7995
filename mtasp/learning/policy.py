"""Inference-only policies, as actor services run them: one PolicyNet, weights in, actions out.

``Policy(spec, role, network_config)`` builds the network from the spec alone;
``load_bytes`` takes the safetensors bytes that :meth:`MTASPLearner.policy_bytes` (or the
model registry) hands out, and ``version`` is the learner's integer version of them, so an
actor can report the policy lag of every action it takes.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import torch

from mtasp.config.algorithm import NetworkConfig
from mtasp.learning import weights
from mtasp.learning.maps import network_maps
from mtasp.learning.networks import (
    ActionScaler,
    PolicyNet,
    check_role,
    is_goal_conditioned,
    map_block,
    network_spec,
)
from mtasp.roles import ROLES
from mtasp.tasks.base import TaskObservation, TaskSpec


def observation_inputs(spec: TaskSpec, role: str, observation: TaskObservation,
                       block: int) -> tuple[torch.Tensor, torch.Tensor | None]:
    """A batch of one: the (vector, map) inputs of ``role``'s networks for ``observation``.

    The map is pooled by ``block`` and its goal channel redrawn from the desired goal,
    exactly as the learner does for stored transitions, so acting and training see the
    same input.
    """
    parts = [observation.vector]
    goal = None
    if is_goal_conditioned(role):
        if observation.desired_goal is None:
            raise ValueError(f"the {role} needs an observation with a desired goal")
        goal = observation.desired_goal[None]
        parts.append(observation.desired_goal)
    vector = torch.from_numpy(np.concatenate(parts).astype(np.float32))[None]
    if spec.occupancy_map is None:
        return vector, None
    if observation.occupancy_map is None:
        raise ValueError(f"task '{spec.name}' has maps but the observation has none")
    maps = network_maps(spec, block, np.asarray(observation.occupancy_map[None, :2], dtype=np.uint8), goal)
    return vector, torch.from_numpy(maps).to(torch.float32)


def batch_inputs(spec: TaskSpec, role: str, observations: list[TaskObservation],
                 block: int) -> tuple[torch.Tensor, torch.Tensor | None]:
    """:func:`observation_inputs` of several observations at once, one row each."""
    goal_conditioned = is_goal_conditioned(role)
    goals = [o.desired_goal for o in observations]
    present = [g for g in goals if g is not None]
    if goal_conditioned and len(present) != len(goals):
        raise ValueError(f"the {role} needs observations with a desired goal")
    vectors = [np.concatenate([o.vector, g]) if goal_conditioned else o.vector
               for o, g in zip(observations, goals, strict=True)]
    vector = torch.from_numpy(np.stack(vectors).astype(np.float32))
    if spec.occupancy_map is None:
        return vector, None
    maps = [o.occupancy_map for o in observations]
    car_obstacles = [np.asarray(m[:2], dtype=np.uint8) for m in maps if m is not None]
    if len(car_obstacles) != len(maps):
        raise ValueError(f"task '{spec.name}' has maps but an observation has none")
    goal_rows = np.stack(present) if goal_conditioned else None
    pooled = network_maps(spec, block, np.stack(car_obstacles), goal_rows)
    return vector, torch.from_numpy(pooled).to(torch.float32)


def explore(actions: np.ndarray, sigmas: float | list[float], rngs: list[np.random.Generator],
            scaler: ActionScaler) -> np.ndarray:
    """Normalised actions plus each row's Gaussian noise from its own generator, in the task's units.

    ``sigmas`` is one std for every row, or one per row (0: no noise, no draw). Row i gets
    exactly what :meth:`Policy.act` gives it alone, to the bit: the same draws from its own
    generator, and the same float precision (a noisy row is float64 until it is scaled), so a
    rollout does not depend on which others were batched with it.
    """
    per_row = [float(sigmas)] * len(actions) if isinstance(sigmas, float | int) else list(sigmas)
    noisy = np.asarray([sigma > 0.0 for sigma in per_row], dtype=bool)
    out = np.empty(actions.shape, np.float32)
    if (~noisy).any():
        out[~noisy] = scaler.to_env(actions[~noisy])
    if noisy.any():
        rows = [np.clip(actions[i] + rngs[i].normal(0.0, per_row[i], actions[i].shape), -1.0, 1.0)
                for i in np.flatnonzero(noisy)]
        out[noisy] = scaler.to_env(np.stack(rows))
    return out


def policy_metadata(spec: TaskSpec, role: str, version: int) -> dict[str, str]:
    return {"kind": "policy", "task": spec.name, "role": role, "version": str(version)}


class Policy:
    """A deterministic TD3 actor with Gaussian exploration, on the CPU."""

    def __init__(self, spec: TaskSpec, role: str, network_config: NetworkConfig) -> None:
        self.spec, self.role = network_spec(spec, network_config), check_role(role)
        self.net = PolicyNet(spec, role, network_config).eval().requires_grad_(False)
        self.scaler = ActionScaler(spec)
        self.block = map_block(network_config)
        self.version = 0

    @torch.no_grad()
    def act(self, obs: TaskObservation, explore_sigma: float, rng: np.random.Generator) -> np.ndarray:
        """The action for ``obs`` in the task's units, clipped to its bounds.

        ``explore_sigma`` is the std of the Gaussian noise, as a fraction of the action
        half-range (0 for evaluation).
        """
        action = self.net(*observation_inputs(self.spec, self.role, obs, self.block))[0].numpy()
        if explore_sigma > 0.0:
            action = np.clip(action + rng.normal(0.0, explore_sigma, action.shape), -1.0, 1.0)
        return self.scaler.to_env(action)

    def act_batch(self, observations: list[TaskObservation], explore_sigma: float | list[float],
                  rngs: list[np.random.Generator]) -> np.ndarray:
        """:meth:`act` for several observations in one forward pass; row i's noise from ``rngs[i]``.

        ``explore_sigma`` is one std for all rows or one per row (trials of an actor service
        may mix training and evaluation).
        """
        with torch.no_grad():
            actions = self.net(*batch_inputs(self.spec, self.role, observations, self.block)).numpy()
        return explore(actions, explore_sigma, rngs, self.scaler)

    def to_bytes(self) -> bytes:
        return weights.to_bytes({"policy": self.net}, policy_metadata(self.spec, self.role, self.version))

    def load_bytes(self, data: bytes) -> None:
        """Load weights from :meth:`to_bytes` / ``MTASPLearner.policy_bytes``; sets ``version``."""
        meta = weights.metadata_of(data)
        role = meta.get("role", "")
        # A student's weights fit an intern's network and back: same inputs, same shapes.
        if (meta.get("kind") != "policy" or role not in ROLES
                or is_goal_conditioned(role) != is_goal_conditioned(self.role)):
            raise ValueError(f"these weights are a {role or '?'} {meta.get('kind', '?')}, "
                             f"not a {self.role} policy")
        weights.from_bytes({"policy": self.net}, data, f"{self.role} policy")
        self.version = int(meta.get("version", 0))


class Actor(Protocol):
    """What plays a role in a turn: :class:`Policy`, or :class:`RandomPolicy`."""

    version: int

    def act(self, obs: TaskObservation, explore_sigma: float, rng: np.random.Generator) -> np.ndarray: ...


class RandomPolicy:
    """Uniformly random actions within the task's bounds: the floor every learned policy must beat.

    It acts like a :class:`Policy` (same ``act`` signature, ``version`` 0) and ignores the
    observation, the exploration noise and the ``rng`` it is handed: its actions come from
    its own generator (a stream of :mod:`mtasp.seeding` of the caller's choosing), never from
    one that a turn's goal or start state is drawn from.
    """

    version = 0

    def __init__(self, spec: TaskSpec, rng: np.random.Generator) -> None:
        self.spec, self.rng = spec, rng

    def act(self, obs: TaskObservation | None, explore_sigma: float,
            rng: np.random.Generator | None) -> np.ndarray:
        action = self.spec.action
        if action.low is None or action.high is None:
            raise ValueError(f"{self.spec.name}: a random policy needs bounded actions")
        return self.rng.uniform(action.low, action.high).astype(action.dtype)
