"""Weights as safetensors (never pickle): modules <-> bytes or files, with string metadata."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import load as load_bytes
from safetensors.torch import save as save_bytes
from torch import nn

FORMAT = "mtasp-weights/1"


def state_of(modules: Mapping[str, nn.Module]) -> dict[str, torch.Tensor]:
    """One flat ``prefix.key -> tensor`` dict of the modules' state dicts (CPU, contiguous)."""
    return {f"{prefix}.{key}": value.detach().to("cpu").contiguous()
            for prefix, module in modules.items() for key, value in module.state_dict().items()}


def load_state(modules: Mapping[str, nn.Module], tensors: Mapping[str, torch.Tensor], origin: str) -> None:
    """Load ``tensors`` (as written by :func:`state_of`) into ``modules``; every key must match."""
    expected = state_of(modules)
    missing, unexpected = sorted(set(expected) - set(tensors)), sorted(set(tensors) - set(expected))
    if missing or unexpected:
        raise ValueError(f"{origin}: weights do not fit these networks "
                         f"(missing {missing[:3]}, unexpected {unexpected[:3]})")
    for prefix, module in modules.items():
        head = f"{prefix}."
        state = {k[len(head):]: v for k, v in tensors.items() if k.startswith(head)}
        for key, value in state.items():
            if value.shape != expected[f"{head}{key}"].shape:
                raise ValueError(f"{origin}: {head}{key} has shape {tuple(value.shape)}, "
                                 f"expected {tuple(expected[head + key].shape)}")
        module.load_state_dict(state)


def to_bytes(modules: Mapping[str, nn.Module], metadata: Mapping[str, str]) -> bytes:
    return save_bytes(state_of(modules), metadata={"format": FORMAT, **metadata})


def metadata_of(data: bytes) -> dict[str, str]:
    """The metadata header of safetensors ``data`` (without reading the tensors)."""
    import json
    import struct

    (size,) = struct.unpack("<Q", data[:8])
    return dict(json.loads(data[8:8 + size]).get("__metadata__", {}))


def from_bytes(modules: Mapping[str, nn.Module], data: bytes, origin: str = "weights") -> dict[str, str]:
    """Load safetensors ``data`` into ``modules``; return its metadata."""
    load_state(modules, load_bytes(data), origin)
    return metadata_of(data)


def save_file(path: str | Path, modules: Mapping[str, nn.Module], metadata: Mapping[str, str]) -> None:
    Path(path).write_bytes(to_bytes(modules, metadata))


def load_file(path: str | Path, modules: Mapping[str, nn.Module]) -> dict[str, str]:
    path = Path(path)
    with safe_open(str(path), framework="pt") as handle:
        tensors = {key: handle.get_tensor(key) for key in handle.keys()}  # noqa: SIM118 - not a dict
        metadata = dict(handle.metadata() or {})
    load_state(modules, tensors, str(path))
    return metadata
