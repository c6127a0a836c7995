"""The actor service's batched inference: each trial gets its own action, a lone trial never waits.

Real policies (FetchReach-shaped networks with distinct weights), real asyncio sessions;
an action computed in a batch must equal what ``Policy.act`` gives that observation alone
(same generator seed, same noise level), to float rounding of a batched matrix product.
"""

from __future__ import annotations

import asyncio
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import torch
from mtasp.app.actors.inference import InferenceBatcher

from mtasp.config import NetworkConfig
from mtasp.learning.policy import Policy
from mtasp.tasks.base import TaskObservation
from tests.learning.toy import toy_spec

SPEC = toy_spec()


def _policy(seed: int) -> Policy:
    torch.manual_seed(seed)
    policy = Policy(SPEC, "student", NetworkConfig(hidden_sizes=(16, 16), normalize_inputs=False))
    policy.version = seed
    return policy


def _observation(i: int) -> TaskObservation:
    rng = np.random.default_rng(100 + i)
    return TaskObservation(vector=rng.normal(size=4).astype(np.float32),
                           achieved_goal=np.zeros(2, np.float32),
                           desired_goal=rng.uniform(-1, 1, 2).astype(np.float32))


class _Offload:
    """A worker thread, counting the calls it runs."""

    def __init__(self) -> None:
        self.pool, self.calls = ThreadPoolExecutor(1), 0

    async def __call__(self, function, *args):
        self.calls += 1
        return await asyncio.get_running_loop().run_in_executor(self.pool, function, *args)


def _tick(batcher, sessions, owners, sigmas, rngs, tick: int):
    """Every session asks for its action at once, as the trials' observations arrive."""
    return asyncio.gather(*[batcher.act(s, p, _observation(10 * tick + i), sigma, rng)
                            for i, (s, p, sigma, rng) in enumerate(zip(sessions, owners, sigmas, rngs,
                                                                       strict=True))])


def test_each_trial_gets_its_own_action_from_one_forward_pass_per_policy() -> None:
    student, other = _policy(1), _policy(2)
    sigmas = [0.0, 0.3, 0.0, 0.5, 0.2, 0.0]
    owners = [student, student, other, student, other, student]
    offload = _Offload()

    async def main() -> tuple[list, list, int]:
        batcher = InferenceBatcher(offload, window_s=0.05)
        sessions = [object() for _ in owners]
        rngs = [np.random.default_rng(i) for i in range(len(owners))]
        first = await asyncio.wait_for(_tick(batcher, sessions, owners, sigmas, rngs, 0), 10)
        calls = offload.calls
        # from the second tick on, every session is known to be acting: one batch per policy
        second = await asyncio.wait_for(_tick(batcher, sessions, owners, sigmas, rngs, 1), 10)
        return first, second, offload.calls - calls

    first, second, passes = asyncio.run(main())
    assert passes == 2  # one forward pass per policy, none per trial
    for i, (policy, sigma) in enumerate(zip(owners, sigmas, strict=True)):
        rng = np.random.default_rng(i)  # alone, the same generator draws the same noise
        for tick, got in ((0, first[i]), (1, second[i])):
            np.testing.assert_allclose(got, policy.act(_observation(10 * tick + i), sigma, rng),
                                       rtol=1e-5, atol=1e-6, err_msg=f"trial {i} tick {tick}")
    assert len({tuple(a) for a in second}) == len(second)  # distinct observations, distinct actions


def test_a_lone_trial_is_answered_at_once_not_after_the_window() -> None:
    policy, offload = _policy(3), _Offload()

    async def main() -> np.ndarray:
        batcher = InferenceBatcher(offload, window_s=60.0)  # a wait for the window would time out
        session = object()
        first = await asyncio.wait_for(batcher.act(session, policy, _observation(0), 0.0,
                                                   np.random.default_rng(0)), 5)
        second = await asyncio.wait_for(batcher.act(session, policy, _observation(1), 0.0,
                                                    np.random.default_rng(1)), 5)
        return np.stack([first, second])

    actions = asyncio.run(main())
    np.testing.assert_allclose(actions[1], policy.act(_observation(1), 0.0, np.random.default_rng(1)),
                               rtol=1e-5, atol=1e-6)


def test_an_idle_session_is_not_waited_for_and_a_straggler_window_still_flushes() -> None:
    policy, offload = _policy(4), _Offload()

    async def main() -> tuple[np.ndarray, np.ndarray]:
        acting, leaving = object(), object()
        rngs = [np.random.default_rng(0), np.random.default_rng(1)]
        batcher = InferenceBatcher(offload, window_s=0.01)
        await asyncio.wait_for(_tick(batcher, [acting, leaving], [policy] * 2, [0.0] * 2, rngs, 0), 5)
        batcher.window_s = 60.0  # from now on, only the idle call can let the batch go in time
        pending = asyncio.ensure_future(batcher.act(acting, policy, _observation(1), 0.0, rngs[0]))
        await asyncio.sleep(0)  # queued, waiting for the other session (for up to 60 s)
        assert not pending.done()
        batcher.idle(leaving, policy)  # its phase ended: the batch goes without it
        first = await asyncio.wait_for(pending, 5)
        quick = InferenceBatcher(offload, window_s=0.01)
        await asyncio.wait_for(_tick(quick, [acting, leaving], [policy] * 2, [0.0] * 2, rngs, 0), 5)
        # the other session never asks again and never says it is idle: the window flushes
        second = await asyncio.wait_for(quick.act(acting, policy, _observation(2), 0.0, rngs[0]), 5)
        return first, second

    first, second = asyncio.run(main())
    np.testing.assert_allclose(first, policy.act(_observation(1), 0.0, np.random.default_rng(0)),
                               rtol=1e-5, atol=1e-6)
    assert second.shape == (2,)


def test_a_failed_forward_pass_fails_every_waiting_trial() -> None:
    class Broken(Policy):
        def act_batch(self, *args):
            raise RuntimeError("inference failed")

    policy = Broken(SPEC, "student", NetworkConfig(hidden_sizes=(8,)))

    async def main() -> None:
        batcher = InferenceBatcher(_Offload(), window_s=0.01)
        request = batcher.act(object(), policy, _observation(0), 0.0, np.random.default_rng(0))
        await asyncio.wait_for(request, 5)

    with pytest.raises(RuntimeError, match="inference failed"):
        asyncio.run(main())
