"""Fakes of the Cogment SDK objects the launcher talks to: no processes, no sockets.

They behave as the SDK 2.10.1 does where it matters: ``watch_trials`` swallows its own
cancellation and ends cleanly (``cogment/control.py``), and re-raises every gRPC error
but UNAVAILABLE.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from typing import Any

import grpc


class FakeRpcError(grpc.aio.AioRpcError):
    """A gRPC error as the SDK re-raises it."""

    def __init__(self, code: grpc.StatusCode = grpc.StatusCode.INTERNAL, details: str = "boom") -> None:
        super().__init__(code, grpc.aio.Metadata(), grpc.aio.Metadata(), details)


@dataclass
class EndedInfo:
    trial_id: str
    tick_id: int = 4


@dataclass
class FakeController:
    """A lifecycle endpoint: ``start_trial`` records, ``end(id)`` ends a trial on the watch stream."""

    started: list[str] = field(default_factory=list)
    terminated: list[str] = field(default_factory=list)
    refuse: set[str] = field(default_factory=set)

    def __post_init__(self) -> None:
        self.events: asyncio.Queue = asyncio.Queue()
        self._start = asyncio.Event()

    async def start_trial(self, trial_id_requested: str, trial_params: Any) -> str:
        if trial_id_requested in self.refuse:
            raise FakeRpcError(grpc.StatusCode.ALREADY_EXISTS, "already used")
        self.started.append(trial_id_requested)
        self._start.set()
        return trial_id_requested

    async def wait_started(self, trial_id: str) -> None:
        """Return once ``trial_id`` has been started."""
        while trial_id not in self.started:
            self._start.clear()
            await self._start.wait()

    async def terminate_trial(self, ids: list[str], hard: bool = False) -> None:
        self.terminated += ids

    def end(self, trial_id: str, tick_id: int = 4) -> None:
        self.events.put_nowait(EndedInfo(trial_id, tick_id))

    def stop_stream(self) -> None:
        """The stream ends cleanly (what the SDK does on UNAVAILABLE)."""
        self.events.put_nowait(None)

    def fail_stream(self, error: BaseException) -> None:
        self.events.put_nowait(error)

    async def watch_trials(self, trial_state_filters: Any = (), full_info: bool = False):
        try:
            while True:
                event = await self.events.get()
                if event is None:
                    return
                if isinstance(event, BaseException):
                    raise event
                yield event
        except asyncio.CancelledError:  # as the SDK: a cancelled watch ends cleanly
            return


@dataclass
class ModelInfo:
    iteration: int
    properties: dict[str, str]


class FakeRegistry:
    """A model registry in memory: ``publish_model`` versions, ``iteration_updates`` follows them.

    ``iteration_updates`` yields the latest version first (if any), then every new one, as
    the SDK's ``ModelRegistry.iteration_updates`` does; ``break_stream(model, error)`` ends
    the model's followers with ``error``.
    """

    def __init__(self) -> None:
        self.versions: dict[str, list[ModelInfo]] = {}
        self._followers: dict[str, list[asyncio.Queue]] = {}

    async def get_model_info(self, model: str) -> ModelInfo | None:
        versions = self.versions.get(model)
        return versions[-1] if versions else None

    async def publish_model(self, model: str, data: bytes, properties: dict[str, str]) -> ModelInfo:
        versions = self.versions.setdefault(model, [])
        info = ModelInfo(len(versions) + 1, dict(properties))
        versions.append(info)
        for queue in self._followers.get(model, []):
            queue.put_nowait(info)
        return info

    def break_stream(self, model: str, error: BaseException) -> None:
        for queue in self._followers.get(model, []):
            queue.put_nowait(error)

    async def iteration_updates(self, model: str):
        queue: asyncio.Queue = asyncio.Queue()
        self._followers.setdefault(model, []).append(queue)
        if self.versions.get(model):
            queue.put_nowait(self.versions[model][-1])
        while True:
            event = await queue.get()
            if isinstance(event, BaseException):
                raise event
            yield event
