"""PolicyNet and CriticNet, built from a :class:`~mtasp.tasks.base.TaskSpec` (never a live env).

Inputs by role:

* ``teacher``: state vector + occupancy map channels car/obstacles (a teacher has no goal);
* ``student`` / ``intern``: state vector + goal + the 3-channel map (goal disk included).

Vector-only tasks (``spec.occupancy_map is None``, e.g. FetchReach) use vectors only, and so does
any task with ``map_encoder: none`` (:func:`network_spec`).
Every network works in the *normalised* action space [-1, 1]^d; :class:`ActionScaler`
maps to and from the task's bounds, so noise scales and the action penalty are fractions
of the action range for every task.

The map encoder. The map is binary and sparse, and the car position and the goal are in
the vector too, so a full-resolution CNN spends most of its time on zeros. The default
``pooled`` encoder sees the map block-max-pooled 75x75 -> 15x15 (5x5 blocks: a 2x2 m box
and the car blob survive pooling as occupied cells; ``mtasp.learning.maps.network_maps``
pools on uint8 before any float conversion) and runs two small 3x3 convs there. See
``benchmarks/updates.py`` for its speed against the full-resolution strided CNN (``cnn``).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from torch import nn
from torch.nn.functional import linear

from mtasp.config.algorithm import NetworkConfig
from mtasp.learning.maps import network_map_shape
from mtasp.roles import ROLES
from mtasp.tasks.base import TaskSpec


def check_role(role: str) -> str:
    if role not in ROLES:
        raise ValueError(f"unknown role '{role}'; expected one of {', '.join(ROLES)}")
    return role


def is_goal_conditioned(role: str) -> bool:
    return check_role(role) != "teacher"


def network_spec(spec: TaskSpec, config: NetworkConfig) -> TaskSpec:
    """``spec`` as the networks, policies and replay buffers see it: without its map when
    ``config.map_encoder`` is "none", so a map task is learned as a vector task."""
    if config.map_encoder == "none" and spec.occupancy_map is not None:
        return dataclasses.replace(spec, occupancy_map=None, map_grid=None)
    return spec


def input_sizes(spec: TaskSpec, role: str) -> tuple[int, int]:
    """(vector input size, map channels) of ``role`` on ``spec``; 0 map channels for vector tasks."""
    vector = spec.observation.size + (spec.goal.size if is_goal_conditioned(role) else 0)
    if spec.occupancy_map is None:
        return vector, 0
    return vector, 3 if is_goal_conditioned(role) else 2


class RunningNormalizer(nn.Module):
    """Standardises inputs with running mean/variance (Chan's parallel update), clipped.

    The statistics are buffers, so they travel with the weights (``state_dict``), and are
    updated only by the learner (:meth:`update`), never by a forward pass.
    """

    count: torch.Tensor  # buffers (register_buffer), declared for the type checker
    mean: torch.Tensor
    var: torch.Tensor

    def __init__(self, size: int, clip: float, enabled: bool = True) -> None:
        super().__init__()
        self.clip, self.enabled = clip, enabled
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("var", torch.ones(size, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        if not self.enabled or len(x) == 0:
            return
        x = x.to(torch.float64)
        n, mean, var = len(x), x.mean(0), x.var(0, unbiased=False)
        total = self.count + n
        delta = mean - self.mean
        self.var.copy_((self.var * self.count + var * n + delta ** 2 * self.count * n / total) / total)
        self.mean.add_(delta * n / total)
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.normalize(x)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` without ``nn.Module.__call__`` (see :func:`run_mlp`)."""
        if not self.enabled:
            return x
        mean, std = self.statistics(x.dtype)
        return torch.clamp((x - mean) / std, -self.clip, self.clip)

    def statistics(self, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean, std) in ``dtype``, recomputed only after the statistics changed.

        Every in-place change of a buffer (``update``, ``load_state_dict``, a ``copy_``)
        bumps its version counter, which keys the cache; the conversion was a third of
        the normaliser's cost, paid on every forward pass.
        """
        key = (self.mean._version, self.var._version, id(self.mean), id(self.var), dtype)
        cached = getattr(self, "_cached", None)
        if cached is None or cached[0] != key:
            std = torch.sqrt(self.var + 1e-8).to(dtype)
            cached = (key, self.mean.to(dtype), std)
            self._cached = cached
        return cached[1], cached[2]


def _conv_stack(in_channels: int, channels: tuple[int, ...], strides: list[int]) -> nn.Sequential:
    """3x3 convs with ReLUs, flattened at the end (just a flatten when ``channels`` is empty)."""
    layers: list[nn.Module] = []
    for out_channels, stride in zip(channels, strides, strict=True):
        layers += [nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1), nn.ReLU()]
        in_channels = out_channels
    return nn.Sequential(*layers, nn.Flatten())


def map_block(config: NetworkConfig) -> int:
    """The block size maps are max-pooled by before the encoder (1: full resolution)."""
    return config.map_pool if config.map_encoder == "pooled" else 1


class MapEncoder(nn.Module):
    """Binary occupancy map ``[B, C, h, w]`` (pooled by :func:`map_block`) -> ``[B, map_features]``.

    ``pooled``: optional 3x3 convs on the pooled map (the last one stride 2; none by default:
    a linear layer on the flattened 3x15x15 map is ~7x cheaper than even two tiny convs on
    the CPU, and the car and goal positions are in the vector anyway), then a linear layer.
    ``cnn``: stride-2 3x3 convs on the full-resolution map, a linear layer (the naive baseline).
    """

    def __init__(self, channels_in: int, map_shape: tuple[int, int], config: NetworkConfig) -> None:
        super().__init__()
        n = len(config.map_channels)
        strides = ([1] * (n - 1) + [2])[:n] if config.map_encoder == "pooled" else [2] * n
        self.convs = _conv_stack(channels_in, config.map_channels, strides)
        with torch.no_grad():
            flat = self.convs(torch.zeros(1, channels_in, *map_shape)).shape[1]
        self.head = nn.Sequential(nn.Linear(flat, config.map_features), nn.ReLU())

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        return self.head(self.convs(maps))


class ObservationEncoder(nn.Module):
    """Normalised vector input, concatenated with the map features (if the task has a map)."""

    def __init__(self, spec: TaskSpec, role: str, config: NetworkConfig) -> None:
        super().__init__()
        spec = network_spec(spec, config)
        vector_size, map_channels = input_sizes(spec, role)
        self.normalizer = RunningNormalizer(vector_size, config.normalize_clip, config.normalize_inputs)
        self.map_encoder = (MapEncoder(map_channels, network_map_shape(spec, map_block(config)), config)
                            if map_channels else None)
        self.size = vector_size + (config.map_features if map_channels else 0)

    def forward(self, vector: torch.Tensor, maps: torch.Tensor | None) -> torch.Tensor:
        return self.encode(vector, maps)

    def encode(self, vector: torch.Tensor, maps: torch.Tensor | None) -> torch.Tensor:
        """:meth:`forward` without ``nn.Module.__call__`` (see :func:`run_mlp`)."""
        features = self.normalizer.normalize(vector)
        if self.map_encoder is None:
            return features
        return torch.cat([features, self.map_encoder(maps)], dim=1)


def _mlp(size_in: int, hidden: tuple[int, ...], size_out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(size_in, width), nn.ReLU()]
        size_in = width
    return nn.Sequential(*layers, nn.Linear(size_in, size_out))


def run_mlp(layers: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """``layers(x)`` for an :func:`_mlp`, each layer's function called directly.

    ``nn.Module.__call__`` checks hooks and tracing state on every call: a 64x64 TD3 update
    makes about 50 such calls, a few percent of an update that is bound by per-call overhead
    (``benchmarks/peers.py``). These networks never have hooks, so the result is the same bit
    for bit. The ReLU is in place: the linear layer before it never needs its output back.
    """
    for layer in layers:
        if isinstance(layer, nn.Linear):
            x = linear(x, layer.weight, layer.bias)
        elif isinstance(layer, nn.ReLU):
            x = torch.relu_(x)
        else:
            raise TypeError(f"run_mlp runs Linear and ReLU layers, not {type(layer).__name__}")
    return x


class PolicyNet(nn.Module):
    """Deterministic actor: (vector, map) -> normalised action in [-1, 1]^d (tanh)."""

    def __init__(self, spec: TaskSpec, role: str, config: NetworkConfig) -> None:
        super().__init__()
        self.encoder = ObservationEncoder(spec, role, config)
        self.torso = _mlp(self.encoder.size, config.hidden_sizes, spec.action.size)

    def forward(self, vector: torch.Tensor, maps: torch.Tensor | None = None) -> torch.Tensor:
        return torch.tanh(run_mlp(self.torso, self.encoder.encode(vector, maps)))


class CriticNet(nn.Module):
    """Twin Q-functions: (vector, map, normalised action) -> (q1, q2), each ``[B]``.

    The two heads share the observation encoder (as in DrQ/SB3 with a shared features
    extractor): the map encoder dominates the cost, and their independent MLPs keep the
    twin estimates apart.
    """

    def __init__(self, spec: TaskSpec, role: str, config: NetworkConfig) -> None:
        super().__init__()
        self.encoder = ObservationEncoder(spec, role, config)
        size_in = self.encoder.size + spec.action.size
        self.q1 = _mlp(size_in, config.hidden_sizes, 1)
        self.q2 = _mlp(size_in, config.hidden_sizes, 1)

    def forward(self, vector: torch.Tensor, maps: torch.Tensor | None,
                action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([self.encoder.encode(vector, maps), action], dim=1)
        return run_mlp(self.q1, x).squeeze(1), run_mlp(self.q2, x).squeeze(1)

    def q1_only(self, vector: torch.Tensor, maps: torch.Tensor | None, action: torch.Tensor) -> torch.Tensor:
        """Q1 alone (the actor loss needs no Q2): ``[B]``."""
        return run_mlp(self.q1, torch.cat([self.encoder.encode(vector, maps), action], dim=1)).squeeze(1)


def make_networks(spec: TaskSpec, role: str, config: NetworkConfig) -> tuple[PolicyNet, CriticNet]:
    """The (PolicyNet, CriticNet) pair of ``role`` on ``spec``."""
    check_role(role)
    return PolicyNet(spec, role, config), CriticNet(spec, role, config)


class ActionScaler:
    """Maps normalised actions in [-1, 1] to the task's bounds and back."""

    def __init__(self, spec: TaskSpec) -> None:
        low, high = spec.action.low, spec.action.high
        if low is None or high is None:
            raise ValueError(f"task '{spec.name}' has an unbounded action space; TD3 needs bounds")
        self.low, self.high = low.astype(np.float32), high.astype(np.float32)
        self.centre, self.half = (self.high + self.low) / 2, (self.high - self.low) / 2

    def to_env(self, normalised: np.ndarray) -> np.ndarray:
        return np.clip(self.centre + self.half * normalised, self.low, self.high).astype(np.float32)

    def to_normalised(self, action: np.ndarray) -> np.ndarray:
        return np.clip((action - self.centre) / self.half, -1.0, 1.0).astype(np.float32)
