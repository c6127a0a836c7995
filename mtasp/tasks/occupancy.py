"""The wire form of binary occupancy maps: bit-packing, generic over channels and sizes.

A map is ``uint8[..., C, H, W]`` with values in {0, 1}. Each channel is packed separately with
:func:`numpy.packbits` (big-endian bit order, padded to a whole byte), so a 75x75 channel takes
704 bytes and a codec or a replay buffer can store or drop channels independently (trajectories
keep channels 0-1 and redraw the goal channel from the goal).
"""

from __future__ import annotations

import math

import numpy as np


def packed_size(channels: int, shape: tuple[int, int]) -> int:
    """Bytes of ``channels`` packed channels of ``shape`` (rows, cols)."""
    return channels * math.ceil(shape[0] * shape[1] / 8)


def pack_map(maps: np.ndarray) -> np.ndarray:
    """``uint8[..., C, H, W]`` binary maps -> ``uint8[..., C * ceil(H * W / 8)]``."""
    maps = np.asarray(maps)
    if maps.ndim < 3:
        raise ValueError(f"maps must be [..., channels, rows, cols], got shape {maps.shape}")
    if maps.dtype != np.uint8 and maps.dtype != np.bool_:
        raise ValueError(f"maps must be uint8 or bool, got {maps.dtype}")
    if maps.dtype == np.uint8 and maps.size and maps.max() > 1:
        raise ValueError("maps must be binary (values 0 or 1)")
    *lead, channels, rows, cols = maps.shape
    flat = maps.reshape(*lead, channels, rows * cols)
    return np.packbits(flat, axis=-1).reshape(*lead, -1)


def unpack_map(packed: np.ndarray, channels: int, shape: tuple[int, int]) -> np.ndarray:
    """Inverse of :func:`pack_map`: ``uint8[..., bytes]`` -> ``uint8[..., channels, rows, cols]``."""
    packed = np.asarray(packed)
    if packed.dtype != np.uint8:
        raise ValueError(f"packed maps must be uint8, got {packed.dtype}")
    expected = packed_size(channels, shape)
    if packed.ndim < 1 or packed.shape[-1] != expected:
        raise ValueError(f"packed maps have {packed.shape[-1] if packed.ndim else 0} bytes per map, "
                         f"expected {expected} for {channels} channels of {shape[0]}x{shape[1]}")
    lead = packed.shape[:-1]
    per_channel = packed.reshape(*lead, channels, expected // channels)
    bits = np.unpackbits(per_channel, axis=-1, count=shape[0] * shape[1])
    return bits.reshape(*lead, channels, *shape)
