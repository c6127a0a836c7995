"""Weights through the Cogment model registry: the trainer publishes, the actors follow.

Naming: agent ``teacher/1`` of run ``r42`` is the registry model ``r42.teacher-1``
(registry ids allow no ``/``). Every episode the trainer publishes one version of every
agent's policy (safetensors bytes, :meth:`MTASPLearner.policy_bytes`), the student last.
The student's version carries an :class:`Announcement` in its properties: which episode
it closes, every agent's learner version, a metrics summary, or an error. The launcher
follows the student model to know when episode ``e + 1`` may start (and shows the
summary); the actors follow every model with :class:`PolicyStore`.
"""

from __future__ import annotations

import asyncio
import json
import logging
import struct
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mtasp.config.algorithm import NetworkConfig
from mtasp.errors import UserError
from mtasp.tasks.base import TaskSpec

if TYPE_CHECKING:  # torch only where a policy is built: the launcher reads announcements alone
    from mtasp.learning.policy import Policy

log = logging.getLogger("mtasp.sdk.model_sync")
ANNOUNCING_AGENT = "student"


def model_id(run_id: str, agent: str) -> str:
    """The registry model of ``agent`` (``teacher/0``, ``student``, ``intern``) in run ``run_id``."""
    return f"{run_id}.{agent.replace('/', '-')}"


def agent_role(agent: str) -> str:
    return agent.split("/", 1)[0]


@dataclass(frozen=True)
class Announcement:
    """What the trainer says with each student version it publishes.

    ``episode`` is the number of episodes whose updates the weights include (0: the
    initial weights); ``versions`` each agent's learner version (what actors report).
    """

    episode: int
    versions: dict[str, int] = field(default_factory=dict)
    summary: dict[str, float] = field(default_factory=dict)
    error: str = ""

    def to_properties(self) -> dict[str, str]:
        return {"episode": str(self.episode), "versions": json.dumps(self.versions),
                "summary": json.dumps(self.summary), "error": self.error}

    @classmethod
    def from_properties(cls, properties: Mapping[str, str]) -> Announcement:
        try:
            return cls(episode=int(properties["episode"]), versions=json.loads(properties["versions"]),
                       summary=json.loads(properties.get("summary", "{}")), error=properties.get("error", ""))
        except (KeyError, ValueError) as error:
            raise ValueError(f"not an MT-ASP announcement: {dict(properties)} ({error})") from None


async def publish_weights(registry: Any, run_id: str, weights: Mapping[str, bytes],
                          announcement: Announcement, store: bool = False) -> dict[str, int]:
    """Publish one version of every agent (the announcing student last); their registry versions.

    With ``store`` the versions are archived (they survive a restart of the registry).
    """
    order = sorted(weights, key=lambda agent: agent == ANNOUNCING_AGENT)
    versions = {}
    send = registry.store_model if store else registry.publish_model
    for agent in order:
        properties = announcement.to_properties() if agent == ANNOUNCING_AGENT else {
            "episode": str(announcement.episode)}
        info = await send(model_id(run_id, agent), weights[agent], properties)
        versions[agent] = info.iteration
    return versions


async def already_published(registry: Any, run_id: str, weights: Mapping[str, bytes],
                            episode: int, archive: Path | None = None) -> set[str]:
    """The agents whose latest registry version already holds exactly ``weights`` for ``episode``.

    A trainer resumed from a checkpoint whose weights made it to the registry before the
    crash publishes them again only for the agents that lack them (no duplicate versions).
    A latest version the registry cannot return (damaged in its ``archive``) is a
    :class:`~mtasp.errors.UserError` naming its files and what to do.
    """
    present = set()
    for agent, data in weights.items():
        model = model_id(run_id, agent)
        if await registry.get_model_info(model) is None:
            continue
        latest = await registry.get_iteration_info(model, -1)
        if latest is None or dict(latest.properties).get("episode") != str(episode):
            continue
        stored = await registry.retrieve_model(model, latest.iteration)
        if stored is None:
            raise UserError(_damaged(model, latest.iteration, archive))
        if same_safetensors(stored, data):
            present.add(agent)
    return present


def _damaged(model: str, version: int, archive: Path | None) -> str:
    from mtasp.embedded.model_registry.storage import version_stem

    files = f"{archive / model / version_stem(version)}.json and .data" if archive is not None else ""
    where = (f"its files ({files} with the registry mtasp train starts; another registry's log names them)"
             if files else "its files from the registry's archive (its log names them)")
    return (f"the model registry cannot return version {version} of {model}: it is damaged or missing in "
            f"its archive. Remove {where}, then resume again (the trainer publishes those weights anew)")


def same_safetensors(a: bytes, b: bytes) -> bool:
    """Whether two safetensors files hold the same tensors and metadata.

    Not a byte comparison: the writer orders the metadata entries of its header arbitrarily.
    """
    def parts(data: bytes) -> tuple[dict, bytes]:
        (size,) = struct.unpack("<Q", data[:8])
        return json.loads(data[8:8 + size]), data[8 + size:]

    try:
        return parts(a) == parts(b)
    except (struct.error, ValueError):
        return False


class PolicyStore:
    """The actor side: the latest published :class:`Policy` of each model, loaded once per version.

    ``policy(...)`` waits (at most ``wait_timeout_s``) until the model's latest version holds
    weights of at least ``min_version`` (the learner's integer version), so a trial of
    episode ``e`` never acts with weights older than those the launcher announced.
    Loading (safetensors -> torch) runs on ``offload``, off the event loop.
    """

    def __init__(self, registry: Any, offload: Callable[..., Awaitable[Any]], wait_timeout_s: float) -> None:
        self.registry = registry
        self.offload = offload
        self.wait_timeout_s = wait_timeout_s
        self._latest: dict[str, Any] = {}
        self._loaded: dict[tuple[str, str], tuple[int, Policy]] = {}  # (model, role) -> (iteration, policy)
        self._locks: dict[tuple[str, str], asyncio.Lock] = {}

    async def policy(self, model: str, role: str, spec: TaskSpec, network: NetworkConfig,
                     min_version: int = 0) -> Policy:
        key = (model, role)
        lock = self._locks.setdefault(key, asyncio.Lock())
        async with lock:
            latest = self._latest.get(model)
            if latest is None:
                latest = await self.registry.track_latest_model(model, initial_wait=0)
                self._latest[model] = latest
            try:
                return await asyncio.wait_for(self._wait_for(latest, key, spec, network, min_version),
                                              self.wait_timeout_s)
            except TimeoutError:
                loaded = self._loaded.get(key)
                have = loaded[1].version if loaded else "none"
                raise TimeoutError(f"model {model}: no weights of version >= {min_version} after "
                                   f"{self.wait_timeout_s:.0f} s (latest loaded: {have})") from None

    async def _wait_for(self, latest: Any, key: tuple[str, str], spec: TaskSpec, network: NetworkConfig,
                        min_version: int) -> Policy:
        await latest.wait_for_available()
        while True:
            data, info = latest.get_no_wait()
            loaded = self._loaded.get(key)
            if loaded is None or loaded[0] != info.iteration:
                policy = await self.offload(_build_policy, spec, key[1], network, data)
                self._loaded[key] = loaded = (info.iteration, policy)
                log.info("model %s: loaded registry version %d (policy version %d)",
                         key[0], info.iteration, policy.version)
            if loaded[1].version >= min_version:
                return loaded[1]
            await latest.wait_for_newer(info.iteration)


def _build_policy(spec: TaskSpec, role: str, network: NetworkConfig, data: bytes) -> Policy:
    from mtasp.learning.policy import Policy

    policy = Policy(spec, role, network)
    policy.load_bytes(data)
    return policy
