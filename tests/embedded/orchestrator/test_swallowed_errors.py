"""The orchestrator's links and streams: a peer that goes away is quiet, a surprise is logged loudly.

No processes: the writes and the initialisation are faked.
"""

from __future__ import annotations

import asyncio
import logging
from types import SimpleNamespace

import grpc
import pytest

from mtasp.embedded.orchestrator.actor_link import ActorInitError
from mtasp.embedded.orchestrator.environment_link import EnvironmentInitError, EnvironmentLink
from mtasp.embedded.orchestrator.streams import Outbox
from mtasp.embedded.orchestrator.trial import Trial
from tests.helpers.fakes import FakeRpcError


def written_with(error: BaseException) -> tuple[list[str], bool]:
    async def main():
        failures: list[str] = []

        async def write(message):
            raise error

        outbox = Outbox("t1/env", write, on_failure=failures.append)
        outbox.send("hello")
        assert await outbox.wait_closed(2.0)  # the write failed: the stream is done
        return failures, outbox.broken

    return asyncio.run(main())


def test_a_peer_that_went_away_breaks_the_stream_quietly(caplog):
    caplog.set_level(logging.INFO, "mtasp.orchestrator")
    failures, broken = written_with(FakeRpcError(grpc.StatusCode.UNAVAILABLE, "gone"))
    assert broken
    assert failures == ["write failed: UNAVAILABLE: gone"]
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_an_unexpected_write_error_is_logged_with_the_stream_and_its_traceback(caplog):
    failures, broken = written_with(ValueError("not a message"))
    assert broken
    assert failures == ["write failed: ValueError('not a message')"]
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert errors
    assert "t1/env" in errors[0].getMessage()
    assert errors[0].exc_info is not None


def environment_run(error: BaseException, monkeypatch) -> BaseException:
    async def main():
        trial = SimpleNamespace(id="t1", params=SimpleNamespace(environment=SimpleNamespace(name="env")))
        channel = grpc.aio.insecure_channel("127.0.0.1:1")
        link = EnvironmentLink(trial, channel)

        async def initialise():
            raise error

        monkeypatch.setattr(link, "_initialise", initialise)
        init_done = asyncio.get_running_loop().create_future()
        await link.run(init_done)
        await channel.close()
        return init_done.exception()

    return asyncio.run(main())


def test_an_environment_init_that_fails_as_expected_is_not_a_traceback(caplog, monkeypatch):
    failure = environment_run(EnvironmentInitError("end of stream before init data"), monkeypatch)
    assert isinstance(failure, EnvironmentInitError)
    assert "end of stream" in str(failure)
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]


def test_an_environment_init_that_fails_unexpectedly_is_logged_and_still_ends_the_init(caplog, monkeypatch):
    failure = environment_run(KeyError("impl"), monkeypatch)
    assert isinstance(failure, EnvironmentInitError)
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert errors
    assert "t1" in errors[0].getMessage()
    assert errors[0].exc_info is not None


def test_an_actor_that_is_not_ready_is_one_that_failed_its_init_or_timed_out():
    async def ready(outcome) -> bool:
        done = asyncio.get_running_loop().create_future()
        if outcome is not None:
            done.set_exception(outcome)
        actor = SimpleNamespace(name="a", init_done=done,
                                params=SimpleNamespace(initial_connection_timeout=0.01))
        return await Trial._actor_ready(actor)

    assert asyncio.run(ready(ActorInitError("refused"))) is False
    assert asyncio.run(ready(None)) is False  # timed out
    with pytest.raises(RuntimeError, match="a bug"):  # not mistaken for an actor that failed
        asyncio.run(ready(RuntimeError("a bug")))
