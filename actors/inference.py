"""Batched inference for the actor service: one forward pass per policy for the trials in flight.

The inference-worker design of Sample Factory and SEED RL, inside one asyncio service:
each actor session asks :meth:`InferenceBatcher.act` for its action and awaits it; the
requests for one policy (one model at one version, i.e. one role's weights) are gathered
and answered by one :meth:`~mtasp.learning.policy.Policy.act_batch` call on a worker
thread. A batch goes as soon as every session that is in its own phase has asked (so a
lone trial never waits), or when the gathering window (a few milliseconds) has passed,
whichever is first; a session whose observation is another role's is not waited for.
Each row keeps its own noise level and generator, so every trial gets the action it would
have got alone (``tests/actors/test_inference.py``).
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mtasp.learning.policy import Policy
from mtasp.tasks.base import TaskObservation


@dataclass
class _Batch:
    """The requests gathered for one policy so far."""

    policy: Policy
    observations: list[TaskObservation] = field(default_factory=list)
    sigmas: list[float] = field(default_factory=list)
    rngs: list[np.random.Generator] = field(default_factory=list)
    futures: list[asyncio.Future] = field(default_factory=list)
    timer: asyncio.TimerHandle | None = None


class InferenceBatcher:
    """Gathers the actions asked of each policy and answers them with one forward pass.

    ``offload`` runs a blocking call off the event loop (``mtasp.sdk.context.Offload``);
    ``window_s`` is the longest a request waits for others; ``max_batch`` caps a batch.
    """

    def __init__(self, offload: Callable[..., Awaitable[Any]], window_s: float = 0.002,
                 max_batch: int = 256) -> None:
        if window_s < 0 or max_batch < 1:
            raise ValueError(f"window_s must be >= 0 and max_batch >= 1, got {window_s}, {max_batch}")
        self.offload, self.window_s, self.max_batch = offload, window_s, max_batch
        self._batches: dict[int, _Batch] = {}
        self._acting: dict[int, set[object]] = {}   # policy id -> sessions in their own phase
        self._running: set[asyncio.Task] = set()
        self.forward_passes = 0
        self.actions = 0

    async def act(self, session: object, policy: Policy, observation: TaskObservation, sigma: float,
                  rng: np.random.Generator) -> np.ndarray:
        """``session``'s action for ``observation``, computed with the other sessions' of ``policy``."""
        key = id(policy)
        self._acting.setdefault(key, set()).add(session)
        batch = self._batches.get(key)
        if batch is None:
            batch = self._batches[key] = _Batch(policy)
        future = asyncio.get_running_loop().create_future()
        batch.observations.append(observation)
        batch.sigmas.append(sigma)
        batch.rngs.append(rng)
        batch.futures.append(future)
        if not self._maybe_flush(key) and batch.timer is None:
            batch.timer = asyncio.get_running_loop().call_later(self.window_s, self._flush, key)
        return await future

    def idle(self, session: object, policy: Policy) -> None:
        """``session`` is not acting now (another role's phase, or its trial ended): do not wait for it."""
        key = id(policy)
        acting = self._acting.get(key)
        if acting is not None and session in acting:
            acting.discard(session)
            self._maybe_flush(key)

    def _maybe_flush(self, key: int) -> bool:
        batch = self._batches.get(key)
        if batch is None:
            return False
        waiting_for = len(self._acting.get(key, ()))
        if len(batch.futures) >= min(max(waiting_for, 1), self.max_batch):
            self._flush(key)
            return True
        return False

    def _flush(self, key: int) -> None:
        batch = self._batches.pop(key, None)
        if batch is None:
            return
        if batch.timer is not None:
            batch.timer.cancel()
        task = asyncio.get_running_loop().create_task(self._answer(batch))
        self._running.add(task)  # a reference, until it is done
        task.add_done_callback(self._running.discard)

    async def _answer(self, batch: _Batch) -> None:
        try:
            actions = await self.offload(batch.policy.act_batch, batch.observations, batch.sigmas, batch.rngs)
        except Exception as error:  # noqa: BLE001 - whatever failed, every waiting session sees it, none hangs
            for future in batch.futures:
                if not future.done():
                    future.set_exception(error)
            return
        self.forward_passes += 1
        self.actions += len(batch.futures)
        for future, action in zip(batch.futures, actions, strict=True):
            if not future.done():  # a cancelled session (its trial ended) takes nothing
                future.set_result(action)
