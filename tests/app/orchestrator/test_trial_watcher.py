"""The launcher's trial watcher and its ``race``: every wait resolves, and nothing leaks."""

from __future__ import annotations

import asyncio
import gc

import pytest
from mtasp.app.orchestrator.launcher import TrialWatcher, race

from mtasp.errors import UserError
from tests.helpers.fakes import FakeController, FakeRpcError


def run(coroutine, timeout_s: float = 5.0):
    return asyncio.run(asyncio.wait_for(coroutine, timeout_s))


async def watching() -> tuple[FakeController, TrialWatcher]:
    controller = FakeController()
    watcher = TrialWatcher(controller)
    watcher.start()
    return controller, watcher


def test_an_ended_trial_resolves_its_future():
    async def main():
        controller, watcher = await watching()
        ended = watcher.expect("t1")
        controller.end("t1", tick_id=7)
        info = await ended
        await watcher.close()
        return info.tick_id

    assert run(main()) == 7


@pytest.mark.parametrize("death", ["clean end", "grpc error"])
def test_a_dead_watch_stream_fails_the_pending_and_the_later_expectations(death: str):
    async def main():
        controller, watcher = await watching()
        pending = watcher.expect("t1")
        if death == "clean end":
            controller.stop_stream()
        else:
            controller.fail_stream(FakeRpcError())
        with pytest.raises(UserError, match="lost the orchestrator"):
            await pending
        later = watcher.expect("t2")  # made after the stream died: must not wait for ever
        with pytest.raises(UserError, match="lost the orchestrator"):
            await asyncio.wait_for(later, 1.0)
        await watcher.close()

    run(main())


def test_closing_the_watcher_does_not_fail_the_pending_expectations():
    # The SDK's watch ends cleanly when cancelled; that is a close, not a lost orchestrator.
    async def main():
        _, watcher = await watching()
        pending = watcher.expect("t1")
        await asyncio.sleep(0)  # let the watch start
        await watcher.close()
        return pending

    pending = run(main())
    assert pending.cancelled()


def test_race_cancels_its_work_when_it_is_cancelled():
    async def main():
        work_cancelled = asyncio.Event()

        async def work():
            try:
                await asyncio.Future()
            except asyncio.CancelledError:
                work_cancelled.set()
                raise

        error = asyncio.get_running_loop().create_future()
        racing = asyncio.create_task(race(work(), error))
        await asyncio.sleep(0)
        racing.cancel()
        await asyncio.gather(racing, return_exceptions=True)
        return work_cancelled.is_set()

    assert run(main())


def test_an_interrupted_launch_leaves_no_unretrieved_exception():
    # Ctrl-C or a dead service: the launcher's main task is cancelled while a trial waits on
    # the watcher, then the watcher closes. Nothing may end with an exception no one reads
    # ("Task exception was never retrieved ... lost the orchestrator while trials were running").
    unretrieved = []

    async def main():
        asyncio.get_running_loop().set_exception_handler(lambda loop, context: unretrieved.append(context))
        _, watcher = await watching()
        error = asyncio.get_running_loop().create_future()
        launching = asyncio.create_task(race(watcher.expect("t1"), error))
        await asyncio.sleep(0.01)
        launching.cancel()
        await asyncio.gather(launching, return_exceptions=True)
        await watcher.close()
        await asyncio.sleep(0.01)
        gc.collect()

    run(main())
    gc.collect()
    assert unretrieved == []


def test_race_raises_the_error_that_resolves_first():
    async def main():
        error = asyncio.get_running_loop().create_future()
        error.set_result("the trainer reported: boom")
        await race(asyncio.Future(), error)

    with pytest.raises(UserError, match="the trainer reported: boom"):
        run(main())


def test_race_times_out():
    async def main():
        await race(asyncio.Future(), asyncio.get_running_loop().create_future(), 0.01)

    with pytest.raises(TimeoutError):
        run(main())


def test_a_trial_whose_start_failed_after_the_watch_died_leaves_no_unretrieved_exception():
    unretrieved = []

    async def main():
        asyncio.get_running_loop().set_exception_handler(lambda loop, context: unretrieved.append(context))
        controller, watcher = await watching()
        ended = watcher.expect("t1")
        controller.stop_stream()
        await asyncio.sleep(0.01)       # the watch died: ended holds its failure
        watcher.forget("t1", ended)     # ... and the trial's start failed: no one awaits it
        await watcher.close()

    run(main())
    gc.collect()
    assert unretrieved == []
