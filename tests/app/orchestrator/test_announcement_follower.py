"""The launcher's follower of the trainer's announcements, on a registry in memory."""

from __future__ import annotations

import asyncio

import pytest
from mtasp.app.orchestrator.launcher import AnnouncementFollower

from mtasp.errors import UserError
from mtasp.sdk.model_sync import ANNOUNCING_AGENT, Announcement, model_id
from tests.helpers.fakes import FakeRegistry, FakeRpcError

MODEL = model_id("r1", ANNOUNCING_AGENT)


def run(coroutine, timeout_s: float = 5.0):
    return asyncio.run(asyncio.wait_for(coroutine, timeout_s))


async def announce(registry: FakeRegistry, episode: int, error: str = "") -> None:
    await registry.publish_model(MODEL, b"", Announcement(episode, {"student": episode}, {}, error)
                                 .to_properties())


async def following(registry: FakeRegistry) -> AnnouncementFollower:
    await announce(registry, 0)
    follower = AnnouncementFollower(registry, "r1")
    first = await follower.start(1.0)
    assert first.episode == 0
    return follower


def test_without_the_trainers_model_the_run_and_the_trainer_do_not_belong_together():
    async def main():
        await AnnouncementFollower(FakeRegistry(), "r1").start(1.0)

    with pytest.raises(UserError, match=r"the model registry has no r1\.student"):
        run(main())


def test_waits_return_the_first_announcement_of_at_least_that_episode():
    async def main():
        registry = FakeRegistry()
        follower = await following(registry)
        waiting = asyncio.create_task(follower.wait_for(2, 2.0))
        await announce(registry, 1)
        await asyncio.sleep(0.01)
        assert not waiting.done()
        await announce(registry, 2)
        got = await waiting
        again = await follower.wait_for(1, 1.0)  # already there: at once
        await follower.close()
        return got.episode, again.episode

    assert run(main()) == (2, 2)


def wait_for_episode_1_while(event) -> None:
    """Follow, wait for episode 1 while ``event(registry)`` happens; the wait's outcome."""
    async def main():
        registry = FakeRegistry()
        follower = await following(registry)
        waiting = asyncio.create_task(follower.wait_for(1, 2.0))
        await asyncio.sleep(0)
        await event(registry)
        try:
            await waiting
        finally:
            await follower.close()

    run(main())


def test_an_announced_error_fails_the_wait_with_the_trainers_reason():
    async def error(registry: FakeRegistry) -> None:
        await announce(registry, 0, error="trial r1-e00000-0001 failed: boom")

    with pytest.raises(UserError, match="the trainer reported: trial r1-e00000-0001 failed: boom"):
        wait_for_episode_1_while(error)


def test_a_lost_registry_fails_the_wait():
    async def lost(registry: FakeRegistry) -> None:
        registry.break_stream(MODEL, FakeRpcError())

    with pytest.raises(UserError, match=r"lost the model registry while following r1\.student"):
        wait_for_episode_1_while(lost)


def test_a_missing_publication_times_out_naming_the_episode():
    async def main():
        follower = await following(FakeRegistry())
        try:
            await follower.wait_for(1, 0.05)
        finally:
            await follower.close()

    with pytest.raises(UserError, match="did not publish the weights of episode 1 within"):
        run(main())
