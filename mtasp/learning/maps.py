"""Occupancy maps as the learner stores them (bit-packed) and as its networks see them (pooled).

A :class:`~mtasp.trial.rollout.Phase` carries the car and obstacle channels bit-packed along the
last axis, each channel on whole bytes (``mtasp.tasks.occupancy``: ``uint8[..., 2 * ceil(H * W / 8)]``);
the goal channel is a pure function of the
desired goal (``spec.map_grid.disk(goal)``), so it is never stored: relabelling a transition
with another goal only changes the goal vector, and the map follows. 1e6 transitions of a
75x75 map take 2 * 1,408 bytes each (observation and next observation), about 2.8 GB.

The networks see the map block-max-pooled (:func:`network_maps`; ``network.map_pool``):
the map is binary and sparse, so "is anything in this 5x5 block" keeps what matters (a
2x2 m box, the car blob, the goal disk) at 1/25 of the pixels. Pooling is done here, on
``uint8`` in numpy, not in torch on floats: it costs ~1 ms for a batch of 256 instead of
~10 ms, and the pooled goal channel is computed directly (:func:`pooled_goal_disks`),
never drawn at full resolution. Learner and actors call the same function.
"""

from __future__ import annotations

import numpy as np

from mtasp.tasks import occupancy
from mtasp.tasks.base import MapGrid, TaskSpec

STORED_CHANNELS = 2  # car, obstacles; channel 2 (goal) is redrawn from the goal vector


def pack_map(maps: np.ndarray) -> np.ndarray:
    """``uint8[..., 2, H, W]`` binary maps (car, obstacles) -> packed ``uint8[..., bytes]``."""
    maps = np.asarray(maps)
    if maps.ndim < 3 or maps.shape[-3] != STORED_CHANNELS:
        raise ValueError(f"expected [..., {STORED_CHANNELS}, H, W] maps (car, obstacles), got {maps.shape}")
    return occupancy.pack_map(maps)


def unpack_map(packed: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Inverse of :func:`pack_map`: ``uint8[..., 2, H, W]``."""
    rows, cols = shape
    return occupancy.unpack_map(packed, STORED_CHANNELS, (rows, cols))


def packed_size(spec: TaskSpec) -> int:
    """Bytes of one packed map of ``spec`` (0 for vector-only tasks)."""
    if spec.occupancy_map is None:
        return 0
    return occupancy.packed_size(STORED_CHANNELS, spec.map_size())


def goal_disks(grid: MapGrid, goals: np.ndarray) -> np.ndarray:
    """``grid.disk(goals)`` for a ``[B, 2]`` batch, bit for bit, several times faster.

    The squared distance is separable (dx^2 depends on the column only, dy^2 on the row), so
    it is built from ``[B, W]`` and ``[B, H]`` terms instead of two full ``[B, H, W]`` grids;
    the arithmetic per cell (``dx*dx + dy*dy <= r*r`` in float64) is the same as ``disk``'s.
    """
    rows, cols = grid.size
    goals = np.asarray(goals, dtype=np.float64)
    xs = grid.low[0] + (np.arange(cols) + 0.5) * (grid.high[0] - grid.low[0]) / cols
    ys = grid.high[1] - (np.arange(rows) + 0.5) * (grid.high[1] - grid.low[1]) / rows
    dx, dy = xs[None, :] - goals[:, 0, None], ys[None, :] - goals[:, 1, None]
    squared = (dy * dy)[:, :, None] + (dx * dx)[:, None, :]
    return (squared <= grid.goal_radius * grid.goal_radius).view(np.uint8)


def goal_map(spec: TaskSpec, packed: np.ndarray, goals: np.ndarray | None,
             disks: np.ndarray | None = None) -> np.ndarray:
    """The network's map input: channels 0-1 unpacked, plus the goal disk when ``goals`` is given.

    ``uint8[B, 2 or 3, H, W]``: teachers see no goal (2 channels), goal-conditioned agents
    see ``spec.map_grid.disk(goal)`` as channel 2, exactly as the task draws it. ``disks``
    passes that channel in when the caller already drew it (the next state shares the goal).
    """
    maps = unpack_map(packed, spec.map_size())
    if goals is None:
        return maps
    disks = goal_disks(spec.require_map_grid(), goals) if disks is None else disks
    return np.concatenate([maps, disks[:, None]], axis=1)


def block_or(maps: np.ndarray, block: int) -> np.ndarray:
    """Max-pool binary ``uint8[..., H, W]`` maps by ``block`` x ``block`` (a partial last block counts)."""
    if block == 1:
        return maps
    rows, cols = maps.shape[-2:]
    pad = [(0, 0)] * (maps.ndim - 2) + [(0, -rows % block), (0, -cols % block)]
    maps = np.pad(maps, pad) if any(p[1] for p in pad[-2:]) else maps
    # OR of strided slices: a few vectorised passes over contiguous memory.
    out = maps[..., 0::block, :]
    for i in range(1, block):
        out = out | maps[..., i::block, :]
    pooled = out[..., 0::block]
    for i in range(1, block):
        pooled = pooled | out[..., i::block]
    return pooled


def pooled_goal_disks(grid: MapGrid, goals: np.ndarray, block: int) -> np.ndarray:
    """``block_or(grid.disk(goals), block)`` for a ``[B, 2]`` batch, exactly, without the full grid.

    A block holds a cell of the disk iff the smallest squared distance in it is within
    r^2; that distance is separable (min over the block's rows of dy^2 plus min over its
    columns of dx^2), and rounding is monotone, so the result is bit-identical.
    """
    rows, cols = grid.size
    goals = np.asarray(goals, dtype=np.float64)
    xs = grid.low[0] + (np.arange(cols) + 0.5) * (grid.high[0] - grid.low[0]) / cols
    ys = grid.high[1] - (np.arange(rows) + 0.5) * (grid.high[1] - grid.low[1]) / rows
    dx, dy = xs[None, :] - goals[:, 0, None], ys[None, :] - goals[:, 1, None]
    dx2 = np.minimum.reduceat(dx * dx, np.arange(0, cols, block), axis=1)
    dy2 = np.minimum.reduceat(dy * dy, np.arange(0, rows, block), axis=1)
    return (dy2[:, :, None] + dx2[:, None, :] <= grid.goal_radius * grid.goal_radius).view(np.uint8)


def network_maps(spec: TaskSpec, block: int, car_obstacles: np.ndarray,
                 goals: np.ndarray | None) -> np.ndarray:
    """What a map encoder sees: ``uint8[B, 2 or 3, ceil(H/block), ceil(W/block)]``.

    ``car_obstacles`` are unpacked channels 0-1 ``[B, 2, H, W]``; with ``goals``, the pooled
    goal disk is channel 2 (goal-conditioned roles).
    """
    return with_goal_channel(spec, block, block_or(car_obstacles, block), goals)


def with_goal_channel(spec: TaskSpec, block: int, pooled: np.ndarray, goals: np.ndarray | None,
                      disks: np.ndarray | None = None) -> np.ndarray:
    """Pooled channels 0-1, plus the pooled goal disk of ``goals`` (or the given ``disks``)."""
    if goals is None:
        return pooled
    disks = pooled_goal_disks(spec.require_map_grid(), goals, block) if disks is None else disks
    return np.concatenate([pooled, disks[:, None]], axis=1)


def pool_packed(spec: TaskSpec, block: int, packed: np.ndarray) -> np.ndarray:
    """Packed full maps -> packed pooled maps, the cache the replay buffer keeps next to them.

    Pooling once when a transition is stored, not each time it is sampled, takes the map
    work out of the update (2 x 29 bytes per 15x15 map)."""
    return occupancy.pack_map(block_or(unpack_map(packed, spec.map_size()), block))


def pooled_field(key: str) -> str:
    """The replay field that caches the pooled form of map field ``key``: ``map`` -> ``pooled_map``,
    ``next_map`` -> ``next_pooled_map`` (the names checkpoints store)."""
    return key.replace("map", "pooled_map")


def unpack_pooled(spec: TaskSpec, block: int, packed: np.ndarray) -> np.ndarray:
    return occupancy.unpack_map(packed, STORED_CHANNELS, network_map_shape(spec, block))


def pooled_packed_size(spec: TaskSpec, block: int) -> int:
    return occupancy.packed_size(STORED_CHANNELS, network_map_shape(spec, block))


def network_map_shape(spec: TaskSpec, block: int) -> tuple[int, int]:
    rows, cols = spec.map_size()
    return -(-rows // block), -(-cols // block)
