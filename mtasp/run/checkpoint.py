"""The trainer's checkpoint: everything a killed run needs to go on as if it had not been.

``RUN/checkpoint/`` holds, after episode ``E``:

=============================  =============================================================
``weights/AGENT.safetensors``  every agent's online and target networks (``MTASPLearner.save``)
``config.yaml``, ``learner.json``  the algorithm config; versions and counters
``optimizers/AGENT.safetensors``  the Adam moments of both optimisers of each agent
``replay/BUFFER.safetensors``  the newest ``checkpoint.buffer_tail`` transitions of each
                               replay buffer (each agent's and the demonstrations)
``rng.safetensors``            torch's global generator and each agent's TD3 generator
``state.json``                 the episode counter ``E``; numpy generator states; optimiser
                               hyper-parameters; the trainer's stats; how much of the goal
                               dataset belongs to episodes before ``E``
``manifest.json``              SHA-256 and size of every other file (written last)
=============================  =============================================================

No pickle anywhere: tensors and arrays are safetensors, scalars and RNG states JSON.

Atomicity: a checkpoint is written under ``RUN/.checkpoint.tmp/``, every file fsynced,
then swapped in by :func:`mtasp.atomic.replace_directory`; the previous checkpoint is
kept until the new one is complete. :func:`verify_checkpoint` checks the manifest and
every checksum before anything is loaded, and names the damaged file.

Replay: a buffer holding at most ``buffer_tail`` transitions is saved with its ring layout
(slots, write position), so a resumed run samples exactly what the uninterrupted run
would have; a fuller one keeps its newest ``buffer_tail`` transitions, oldest first (the
resumed run is then a close relative, not a bit-for-bit copy).
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load_file as load_arrays
from safetensors.numpy import save_file as save_arrays

from mtasp.atomic import atomic_write, recover_directory, replace_directory, staging_dir
from mtasp.errors import UserError

if TYPE_CHECKING:  # torch is imported where tensors are saved or loaded: the layout and the
    import torch  # verification (mtasp.run.resume, what `mtasp train` reads first) start no torch

    from mtasp.learning.learner import MTASPLearner
    from mtasp.learning.replay import ReplayBuffer

FORMAT = 1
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
        tensors, groups = _optimizer_state({"policy": td3.policy_optimizer, "critic": td3.critic_optimizer})
        save_tensors(tensors, str(staging / "optimizers" / f"{_file_name(name)}.safetensors"))
        generators[f"agent/{name}"] = td3.generator.get_state()
        agents[name] = {"updates": td3.updates, "actor_updates": td3.actor_updates, "optimizers": groups,
                        "rng": agent.buffer.rng.bit_generator.state}
    save_tensors(generators, str(staging / "rng.safetensors"))
    buffers = _buffers(learner)
    replay = {name: _save_replay(buffer, staging / "replay" / f"{_file_name(name)}.safetensors", buffer_tail)
              for name, buffer in buffers.items()}
    document = {"format": FORMAT, "task": learner.spec.name, "trainer": asdict(state), "agents": agents,
                "learner_rng": learner.rng.bit_generator.state,
                "demonstrations_rng": learner.demos.rng.bit_generator.state, "replay": replay}
    (staging / STATE).write_text(json.dumps(document, indent=1) + "\n")
    files = {str(path.relative_to(staging)): _digest(path) for path in sorted(staging.rglob("*"))
             if path.is_file()}
    manifest = {"format": FORMAT, "task": learner.spec.name, "episode": state.episode, "files": files}
    atomic_write(staging / MANIFEST, (json.dumps(manifest, indent=1) + "\n").encode())
    replace_directory(staging, final)
    size = sum(entry["bytes"] for entry in files.values())
    return SaveReport(final, size, time.perf_counter() - started,
                      all(entry["exact"] for entry in replay.values()))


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
                    tensors[f"{name}/{index}/{key}"] = value.detach().to("cpu").contiguous()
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


def _save_replay(buffer: ReplayBuffer, path: Path, limit: int) -> dict[str, Any]:
    """Save ``buffer`` (its ring layout when it fits in ``limit``, else its newest ``limit``)."""
    exact = len(buffer) <= limit
    arrays, position = buffer.state(limit)
    save_arrays({name: np.ascontiguousarray(values) for name, values in arrays.items()}, str(path))
    return {"file": f"replay/{path.name}", "exact": exact, "size": len(next(iter(arrays.values()))),
            "next": int(position), "added": int(buffer.added), "capacity": buffer.capacity}


def _buffers(learner: MTASPLearner) -> dict[str, ReplayBuffer]:
    """Every replay buffer of ``learner`` by name: each agent's, and the demonstrations."""
    return {**{name: agent.buffer for name, agent in learner.agents.items()}, DEMONSTRATIONS: learner.demos}


def _load_replay(buffer: ReplayBuffer, arrays: dict[str, np.ndarray], meta: dict[str, Any],
                 origin: Path) -> None:
    try:
        buffer.restore(arrays, int(meta["next"]), int(meta["added"]), capacity=meta["capacity"])
    except ValueError as error:
        raise CheckpointError(f"{origin}: {error}") from None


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
    if manifest.get("format") != FORMAT:
        raise CheckpointError(f"{path}: checkpoint format {manifest.get('format')!r}, expected {FORMAT}")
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
        tensors = load_tensors(str(final / "optimizers" / f"{_file_name(name)}.safetensors"))
        _load_optimizers({"policy": td3.policy_optimizer, "critic": td3.critic_optimizer}, tensors,
                         saved["optimizers"])
        agent.buffer.rng.bit_generator.state = saved["rng"]
    learner.rng.bit_generator.state = document["learner_rng"]
    learner.demos.rng.bit_generator.state = document["demonstrations_rng"]
    buffers = _buffers(learner)
    for name, buffer in buffers.items():
        meta = document["replay"][name]
        path = final / meta["file"]
        _load_replay(buffer, load_arrays(str(path)), meta, path)
    return TrainerState(**document["trainer"])
