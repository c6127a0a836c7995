"""The trainer's checkpoint: everything a killed run needs to go on as if it had not been.

``RUN/checkpoint/`` holds, after episode ``E``:

=============================  =============================================================
``weights/AGENT.safetensors``  every agent's online and target networks (``MTASPLearner.save``)
``config.yaml``, ``learner.json``  the algorithm config; versions and counters
``optimizers/AGENT.safetensors``  the Adam moments of both optimisers of each agent
``replay/BUFFER/S-E.safetensors``  the newest ``checkpoint.buffer_tail`` transitions of each
                               replay buffer (each agent's and the demonstrations), in segments:
                               the buffer's ``S``-th to ``E``-th added transitions
``rng.safetensors``            torch's global generator and each agent's TD3 generator
``state.json``                 the episode counter ``E``; numpy generator states; optimiser
                               hyper-parameters (null for an agent not yet updated, whose
                               optimisers were never built); the trainer's stats; how much of
                               the goal dataset belongs to episodes before ``E``
``manifest.json``              SHA-256 and size of every other file (written last)
=============================  =============================================================

No pickle anywhere: tensors and arrays are safetensors, scalars and RNG states JSON.

Atomicity: a checkpoint is written under ``RUN/.checkpoint.tmp/``, every file fsynced,
then swapped in by :func:`mtasp.atomic.replace_directory`; the previous checkpoint is
kept until the new one is complete. :func:`verify_checkpoint` checks the manifest and
every checksum before anything is loaded, and names the damaged file.

Replay: a buffer holding at most ``buffer_tail`` transitions is saved whole with its write
position, so a resumed run samples exactly what the uninterrupted run would have; a fuller
one keeps its newest ``buffer_tail`` transitions (the resumed run is then a close relative,
not a bit-for-bit copy). A buffer is saved in segments of ``SEGMENT`` transitions aligned on
its add count: a full segment never changes, so the next checkpoint hard-links it from the
previous one (copies it where links are not supported) and writes only the unfilled last
segment and what was added since. A checkpoint of a driving run so costs what an episode
added, not the whole tail (up to 1.8 GB with the maps).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load_file as load_arrays
from safetensors.numpy import save as save_array_bytes

from mtasp.atomic import atomic_write, recover_directory, replace_directory, staging_dir
from mtasp.errors import UserError

if TYPE_CHECKING:  # torch is imported where tensors are saved or loaded: the layout and the
    import torch  # verification (mtasp.run.resume, what `mtasp train` reads first) start no torch

    from mtasp.learning.learner import MTASPLearner
    from mtasp.learning.replay import ReplayBuffer

FORMAT = 2  # 2: replay in segments
READABLE_FORMATS = (1, 2)  # 1: one replay file per buffer (checkpoints written before December 2026)
SEGMENT = 1024
"""Transitions per replay segment (segments are aligned on multiples of it)."""
DIR_NAME = "checkpoint"
MANIFEST = "manifest.json"
STATE = "state.json"
DEMONSTRATIONS = "demonstrations"


class CheckpointError(UserError):
    """A checkpoint that cannot be used; the message names the file."""


@dataclass
class TrainerState:
    """What the trainer keeps besides the learner, as of the end of episode ``episode``."""

    episode: int = 0                                   # episodes trained (and published)
    wall_s: float = 0.0                                # training time so far
    goal_records: int = 0                              # goals.jsonl records of episodes < episode
    goal_bytes: int = 0                                # ... and the bytes they take
    stats: dict[str, int] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)
    last_eval: dict[str, float] = field(default_factory=dict)
    action_versions: dict[str, int] = field(default_factory=dict)
    loop_rng: dict[str, Any] = field(default_factory=dict)  # mtasp local: the loop's goal/seed generator
    cpu_s: float = 0.0                                 # mtasp local: the process's CPU time so far


@dataclass(frozen=True)
class SaveReport:
    """What :func:`save_checkpoint` wrote."""

    path: Path
    bytes: int
    seconds: float
    exact_replay: bool
    written_bytes: int = 0     # what this save wrote (the rest: replay segments linked from the previous one)


def checkpoint_dir(run_dir: Path) -> Path:
    return Path(run_dir) / DIR_NAME


def _file_name(agent: str) -> str:
    return agent.replace("/", "-")


# ---------------------------------------------------------------------- save


def save_checkpoint(run_dir: Path, learner: MTASPLearner, state: TrainerState,
                    buffer_tail: int) -> SaveReport:
    """Write the checkpoint of ``learner`` and ``state`` atomically; the previous one stays until then."""
    import torch
    from safetensors.torch import save_file as save_tensors

    started = time.perf_counter()
    final = checkpoint_dir(run_dir)
    staging = staging_dir(final)
    learner.save(staging)
    (staging / "optimizers").mkdir()
    (staging / "replay").mkdir()
    agents: dict[str, Any] = {}
    generators = {"global": torch.get_rng_state()}
    for name, agent in learner.agents.items():
        td3 = agent.td3
        # Optimisers never built were never stepped: nothing to save (None), and building them
        # here would put their import before a fresh trainer's first publish (TD3.optimizers).
        tensors, groups = (_optimizer_state({"policy": td3.policy_optimizer, "critic": td3.critic_optimizer})
                           if td3.optimizers_built else ({}, None))
        save_tensors(tensors, str(staging / "optimizers" / f"{_file_name(name)}.safetensors"))
        generators[f"agent/{name}"] = td3.generator.get_state()
        agents[name] = {"updates": td3.updates, "actor_updates": td3.actor_updates, "optimizers": groups,
                        "rng": agent.buffer.rng.bit_generator.state}
    save_tensors(generators, str(staging / "rng.safetensors"))
    previous = _previous_segments(final)
    replay: dict[str, Any] = {}
    segments: dict[str, dict[str, Any]] = {}  # replay file -> digest, known without reading it back
    linked = 0
    for name, buffer in _buffers(learner).items():
        meta, digests, linked_bytes = _save_replay(buffer, _file_name(name), staging, final,
                                                   previous.get(name, {}), buffer_tail)
        replay[name], linked = meta, linked + linked_bytes
        segments.update(digests)
    document = {"format": FORMAT, "task": learner.spec.name, "trainer": asdict(state), "agents": agents,
                "learner_rng": learner.rng.bit_generator.state,
                "demonstrations_rng": learner.demos.rng.bit_generator.state, "replay": replay}
    (staging / STATE).write_text(json.dumps(document, indent=1) + "\n")
    files = {relative: segments.get(relative) or _digest(staging / relative)
             for relative in sorted(str(path.relative_to(staging)) for path in staging.rglob("*")
                                    if path.is_file())}
    manifest = {"format": FORMAT, "task": learner.spec.name, "episode": state.episode, "files": files}
    atomic_write(staging / MANIFEST, (json.dumps(manifest, indent=1) + "\n").encode())
    replace_directory(staging, final)
    size = sum(entry["bytes"] for entry in files.values())
    return SaveReport(final, size, time.perf_counter() - started,
                      all(entry["exact"] for entry in replay.values()), written_bytes=size - linked)


def _digest(path: Path) -> dict[str, Any]:
    data = path.read_bytes()
    return {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}


def _optimizer_state(optimizers: dict[str, torch.optim.Optimizer]) -> tuple[dict[str, torch.Tensor], dict]:
    """Optimisers -> (their tensors by ``name/param/key``, the JSON rest: groups and scalar state)."""
    import torch

    tensors: dict[str, torch.Tensor] = {}
    rest: dict[str, Any] = {}
    for name, optimizer in optimizers.items():
        saved = optimizer.state_dict()
        scalars: dict[str, dict[str, Any]] = {}
        for index, values in saved["state"].items():
            for key, value in values.items():
                if isinstance(value, torch.Tensor):
                    # A copy: safetensors refuses tensors that share memory, as TD3's step counters do
                    # (views of one tensor, AdamStep).
                    tensors[f"{name}/{index}/{key}"] = value.detach().to("cpu").clone()
                else:
                    scalars.setdefault(str(index), {})[key] = value
        rest[name] = {"param_groups": saved["param_groups"], "scalars": scalars}
    return tensors, rest


def _load_optimizers(optimizers: dict[str, torch.optim.Optimizer], tensors: dict[str, torch.Tensor],
                     rest: dict[str, Any]) -> None:
    for name, optimizer in optimizers.items():
        state: dict[int, dict[str, Any]] = {}
        for key, value in tensors.items():
            owner, index, field_name = key.split("/")
            if owner == name:
                state.setdefault(int(index), {})[field_name] = value
        for index, values in rest[name]["scalars"].items():
            state.setdefault(int(index), {}).update(values)
        optimizer.load_state_dict({"state": state, "param_groups": rest[name]["param_groups"]})


def _save_replay(buffer: ReplayBuffer, name: str, staging: Path, final: Path, previous: dict[str, Any],
                 limit: int) -> tuple[dict[str, Any], dict[str, dict[str, Any]], int]:
    """Save the newest ``limit`` transitions of ``buffer`` as segments under ``staging/replay/NAME/``.

    Full segments of the previous checkpoint (``previous``: file -> its manifest entry and range)
    are linked, the others written. Returns the buffer's entry of ``state.json``, the digests of
    its files, and the bytes linked rather than written.
    """
    kept = min(len(buffer), limit)
    first = buffer.added - kept
    folder = staging / "replay" / name
    folder.mkdir(parents=True)
    files: list[str] = []
    digests: dict[str, dict[str, Any]] = {}
    linked = 0
    for start, end in _segment_ranges(first, buffer.added):
        relative = f"replay/{name}/{start:012d}-{end:012d}.safetensors"
        reusable = previous.get(relative) if end % SEGMENT == 0 else None  # a full segment never changes
        if reusable is not None and _link_or_copy(final / relative, staging / relative):
            digests[relative], linked = reusable, linked + reusable["bytes"]
        else:
            arrays = buffer.between(start, end)
            data = save_array_bytes({key: np.ascontiguousarray(values) for key, values in arrays.items()})
            (staging / relative).write_bytes(data)
            digests[relative] = {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
        files.append(relative)
    meta = {"segments": files, "first": first, "exact": len(buffer) <= limit, "size": kept,
            "next": buffer.position, "added": int(buffer.added), "capacity": buffer.capacity}
    return meta, digests, linked


def _segment_ranges(first: int, end: int) -> list[tuple[int, int]]:
    """``[first, end)`` cut at the multiples of ``SEGMENT``."""
    bounds = [first, *range((first // SEGMENT + 1) * SEGMENT, end, SEGMENT), end]
    return [(a, b) for a, b in itertools.pairwise(bounds) if b > a]


def _link_or_copy(source: Path, target: Path) -> bool:
    """Hard-link ``source`` as ``target`` (a copy where the file system has no links); False if it is gone."""
    try:
        os.link(source, target)
    except FileNotFoundError:
        return False
    except OSError:
        shutil.copyfile(source, target)
    return True


def _previous_segments(final: Path) -> dict[str, dict[str, Any]]:
    """Each buffer's replay files in checkpoint ``final`` (file -> manifest entry); empty if unreadable."""
    try:
        manifest = json.loads((final / MANIFEST).read_text())
        document = json.loads((final / STATE).read_text())
        if manifest.get("format") != FORMAT:
            return {}
        return {name: {file: manifest["files"][file] for file in meta["segments"]}
                for name, meta in document["replay"].items()}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def _buffers(learner: MTASPLearner) -> dict[str, ReplayBuffer]:
    """Every replay buffer of ``learner`` by name: each agent's, and the demonstrations."""
    return {**{name: agent.buffer for name, agent in learner.agents.items()}, DEMONSTRATIONS: learner.demos}


def _load_replay(buffer: ReplayBuffer, final: Path, meta: dict[str, Any]) -> None:
    """Refill ``buffer`` from its segments: as it was when it fit ``buffer_tail``, else its newest ones."""
    from mtasp.learning.replay import ring_slots

    if "file" in meta:  # format 1: the buffer in one file, as state() laid it out
        arrays = _kept_fields(buffer, load_arrays(str(final / meta["file"])))
        _restore(buffer, final, arrays, int(meta["next"]), meta)
        return
    parts = [_kept_fields(buffer, load_arrays(str(final / file))) for file in meta["segments"]]
    try:
        arrays = ({key: np.concatenate([part[key] for part in parts]) for key in parts[0]} if parts
                  else buffer.between(buffer.added, buffer.added))  # no transitions: every field, empty
        size, added = int(meta["size"]), int(meta["added"])
        arrays = {key: values[len(values) - size:] for key, values in arrays.items()}
        if not meta["exact"]:
            _restore(buffer, final, arrays, size, meta)
            return
        # The saved buffer's own layout: each transition back in the slot it sat in.
        slots = ring_slots(int(meta["next"]), added, int(meta["capacity"]), added - size, added)
        ring = {key: np.empty_like(values) for key, values in arrays.items()}
        for key, values in arrays.items():
            ring[key][slots] = values
    except (ValueError, KeyError, IndexError) as error:
        raise CheckpointError(f"{final / 'replay'}: {error}") from None
    _restore(buffer, final, ring, int(meta["next"]), meta)


def _kept_fields(buffer: ReplayBuffer, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``arrays`` less the full maps a pooling buffer no longer keeps (a checkpoint from before it
    kept only the pooled ones: those are in it too); any other mismatch is still an error."""
    from mtasp.learning.replay import MAP_FIELDS

    return {key: values for key, values in arrays.items() if key in buffer.fields or key not in MAP_FIELDS}


def _restore(buffer: ReplayBuffer, final: Path, arrays: dict[str, np.ndarray], position: int,
             meta: dict[str, Any]) -> None:
    try:
        buffer.restore(arrays, position, int(meta["added"]), capacity=meta["capacity"])
    except ValueError as error:
        raise CheckpointError(f"{final / 'replay'}: {error}") from None


# ---------------------------------------------------------------------- verify and load


def verify_checkpoint(run_dir: Path) -> dict[str, Any] | None:
    """The manifest of ``RUN/checkpoint`` after checking every file against it; None if there is none.

    Read-only but for one repair: a crash between the two renames of a swap leaves the
    previous checkpoint at ``.checkpoint.old``, which is put back first.
    """
    final = checkpoint_dir(run_dir)
    recover_directory(final)
    if not final.exists():
        return None
    path = final / MANIFEST
    if not path.is_file():
        raise CheckpointError(f"{path} is missing: {final} is not a complete checkpoint "
                              "(nothing was changed; move the folder away to start the run over)")
    try:
        manifest = json.loads(path.read_text())
        files = manifest["files"]
        episode = int(manifest["episode"])
    except (ValueError, KeyError, TypeError) as error:
        raise CheckpointError(f"{path} is damaged or truncated ({error}); nothing was changed") from None
    if manifest.get("format") not in READABLE_FORMATS:
        raise CheckpointError(f"{path}: checkpoint format {manifest.get('format')!r}, expected one of "
                              f"{READABLE_FORMATS}")
    for name, expected in files.items():
        file = final / name
        if not file.is_file():
            raise CheckpointError(f"{file} is missing from the checkpoint (listed in {path}); "
                                  "nothing was changed")
        actual = _digest(file)
        if actual != expected:
            raise CheckpointError(f"{file} is damaged: {actual['bytes']} bytes with SHA-256 "
                                  f"{actual['sha256'][:12]}..., the manifest says {expected['bytes']} bytes, "
                                  f"{expected['sha256'][:12]}...; nothing was changed")
    manifest["episode"] = episode
    return manifest


def load_checkpoint(run_dir: Path, learner: MTASPLearner) -> TrainerState | None:
    """Restore ``learner`` from ``RUN/checkpoint`` (verified first); the trainer state, or None."""
    import torch
    from safetensors.torch import load_file as load_tensors

    manifest = verify_checkpoint(run_dir)
    if manifest is None:
        return None
    final = checkpoint_dir(run_dir)
    if manifest["task"] != learner.spec.name:
        raise CheckpointError(f"{final / MANIFEST}: a checkpoint of task '{manifest['task']}', "
                              f"not '{learner.spec.name}'")
    document = json.loads((final / STATE).read_text())
    try:
        learner.load(final)
    except (ValueError, KeyError, SafetensorError) as error:
        raise CheckpointError(f"{final}: {error}") from None
    if set(document["agents"]) != set(learner.agents):
        raise CheckpointError(f"{final / STATE}: agents {sorted(document['agents'])}, this run has "
                              f"{sorted(learner.agents)}")
    generators = load_tensors(str(final / "rng.safetensors"))
    torch.set_rng_state(generators["global"])
    for name, agent in learner.agents.items():
        saved = document["agents"][name]
        td3 = agent.td3
        td3.updates, td3.actor_updates = int(saved["updates"]), int(saved["actor_updates"])
        td3.generator.set_state(generators[f"agent/{name}"])
        if saved["optimizers"] is not None:  # None: never stepped, as a fresh optimiser
            tensors = load_tensors(str(final / "optimizers" / f"{_file_name(name)}.safetensors"))
            _load_optimizers({"policy": td3.policy_optimizer, "critic": td3.critic_optimizer}, tensors,
                             saved["optimizers"])
        agent.buffer.rng.bit_generator.state = saved["rng"]
    learner.rng.bit_generator.state = document["learner_rng"]
    learner.demos.rng.bit_generator.state = document["demonstrations_rng"]
    for name, buffer in _buffers(learner).items():
        _load_replay(buffer, final, document["replay"][name])
    return TrainerState(**document["trainer"])
