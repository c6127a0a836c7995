"""The launcher's rounds with fakes (no processes): lost trials are retried, then given up on."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable

import grpc
import pytest
from mtasp.app.orchestrator.launcher import AnnouncementFollower, Launcher, TrialWatcher
from mtasp.app.orchestrator.trials import Endpoints
from tqdm import tqdm

from mtasp.config.run import load_run_config
from mtasp.errors import UserError
from mtasp.sdk.model_sync import ANNOUNCING_AGENT, Announcement, model_id
from mtasp.trial.plan import training_trials
from mtasp.trial.reports import LostTrial, ReportFollower, TrialReport, publish_report
from tests.helpers.fakes import FakeController, FakeRegistry, FakeRpcError

RUN_ID = "r1"
ENDPOINTS = Endpoints(*(f"grpc://127.0.0.1:{port}" for port in range(9000, 9005)))


def config(retries: int = 2):
    return load_run_config("fetch-reach-quick", overrides=[
        "curriculum.n_teachers=2", "curriculum.goals_per_teacher=1", "launcher.trials_in_flight=2",
        f"launcher.trial_retries={retries}", "launcher.retry_backoff_s=0", "launcher.trial_timeout_s=5"])


class Round:
    """A launcher wired to fakes; the trainer's part is played by the test."""

    def __init__(self, retries: int) -> None:
        self.controller = FakeController()
        self.registry = FakeRegistry()
        self.launcher = Launcher(config(retries), RUN_ID, ENDPOINTS, progress=False)
        self.launcher.controller = self.controller
        self.launcher._bar = tqdm(disable=True)
        self.launcher._reports = ReportFollower(self.registry, RUN_ID)
        self.watcher = TrialWatcher(self.controller)
        self.report = TrialReport()

    async def lose(self, trial_id: str) -> None:
        self.report.lost.append(LostTrial(trial_id, "train", 0, 0, "Environment [env] stream failure"))
        await publish_report(self.registry, RUN_ID, self.report)

    async def run(self, trainer: Callable) -> tuple[object, list[str]]:
        """Run episode 0's round while ``trainer(self, done)`` ends trials and reports."""
        await self.registry.publish_model(model_id(RUN_ID, ANNOUNCING_AGENT), b"",
                                          Announcement(0).to_properties())
        await publish_report(self.registry, RUN_ID, self.report)
        follower = AnnouncementFollower(self.registry, RUN_ID)
        self.watcher.start()
        self.launcher._reports.start()
        announcement = await follower.start(5.0)
        done = asyncio.get_running_loop().create_future()
        playing = asyncio.create_task(trainer(self, done))
        try:
            plans = training_trials(self.launcher.config, RUN_ID, 0)
            result = await self.launcher._run_round(plans, self.watcher, announcement, follower, done)
        finally:
            playing.cancel()
            await asyncio.gather(playing, return_exceptions=True)
            await self.watcher.close()
            await follower.close()
            await self.launcher._reports.close()
        return result, self.controller.started

    async def started(self, trial_id: str) -> None:
        await self.controller.wait_started(trial_id)

    async def end_first_attempts(self) -> None:
        """Once both trials of the round started, they end (their records may still be lost)."""
        await self.started(E0[1])
        for trial_id in E0:
            self.controller.end(trial_id)


def run(coroutine, timeout_s: float = 10.0):
    return asyncio.run(asyncio.wait_for(coroutine, timeout_s))


E0 = [f"{RUN_ID}-e00000-0000", f"{RUN_ID}-e00000-0001"]


def test_a_lost_trial_is_started_again_and_counted():
    async def trainer(round: Round, done: asyncio.Future) -> None:
        await round.end_first_attempts()
        await round.lose(E0[1])
        await round.started(f"{E0[1]}-r1")
        round.controller.end(f"{E0[1]}-r1")
        done.set_result("episode 1 announced")

    game = Round(retries=2)
    result, started = run(game.run(trainer))
    assert result == "episode 1 announced"
    assert started == [*E0, f"{E0[1]}-r1"]
    stats = game.launcher.stats
    assert (stats.trials_lost, stats.retries, stats.trials_started, stats.trials_ended) == (1, 1, 3, 3)
    assert stats.lost == [{"trial_id": E0[1], "mode": "train", "episode": 0,
                           "reason": "Environment [env] stream failure"}]


def test_a_trial_lost_more_often_than_the_retries_allow_stops_the_run():
    async def trainer(round: Round, done: asyncio.Future) -> None:
        await round.end_first_attempts()
        await round.lose(E0[0])
        await round.started(f"{E0[0]}-r1")
        round.controller.end(f"{E0[0]}-r1")
        await round.lose(f"{E0[0]}-r1")

    game = Round(retries=1)
    with pytest.raises(UserError, match=r"trial r1-e00000-0000-r1 was lost .*tried 2 times "
                                        r"\(launcher.trial_retries = 1\)"):
        run(game.run(trainer))
    assert game.launcher.stats.trials_lost == 2
    assert game.launcher.stats.retries == 1


def test_with_no_retries_the_first_lost_trial_stops_the_run():
    async def trainer(round: Round, done: asyncio.Future) -> None:
        await round.end_first_attempts()
        await round.lose(E0[1])

    game = Round(retries=0)
    with pytest.raises(UserError, match="tried 1 times"):
        run(game.run(trainer))
    assert game.controller.started == E0


def test_a_lost_trial_of_another_round_is_not_retried():
    async def trainer(round: Round, done: asyncio.Future) -> None:
        await round.lose("r1-e00007-0000")  # an old round's trial, still in the cumulative report
        await round.end_first_attempts()
        done.set_result("in")

    game = Round(retries=2)
    result, started = run(game.run(trainer))
    assert result == "in"
    assert started == E0
    assert game.launcher.stats.retries == 0


def test_the_interns_lease_is_read_off_the_event_loop(tmp_path, monkeypatch):
    import threading

    import mtasp.app.orchestrator.launcher as launcher_module

    readers: list[threading.Thread] = []

    def attached(run_dir, run_id) -> bool:
        readers.append(threading.current_thread())
        return False

    monkeypatch.setattr(launcher_module, "intern_attached", attached)

    async def trainer(round: Round, done: asyncio.Future) -> None:
        await round.end_first_attempts()
        done.set_result("in")

    game = Round(retries=0)
    game.launcher.run_dir = tmp_path
    run(game.run(trainer))
    assert len(readers) == 2
    assert threading.main_thread() not in readers


def _expecting_an_intern(tmp_path, wait_s: float) -> Launcher:
    settings = load_run_config("fetch-reach-quick", overrides=[f"launcher.wait_for_intern_s={wait_s}"])
    return Launcher(settings, RUN_ID, ENDPOINTS, progress=False, run_dir=tmp_path)


def test_the_first_trials_wait_for_an_expected_intern(tmp_path, monkeypatch):
    import threading

    import mtasp.app.orchestrator.launcher as launcher_module

    from mtasp.intern.lease import intern_attached, write_lease

    looked = threading.Event()

    def attached(run_dir, run_id) -> bool:
        found = intern_attached(run_dir, run_id)
        if not found:
            looked.set()  # a look that found no lease of this run
        return found

    monkeypatch.setattr(launcher_module, "intern_attached", attached)

    async def scenario() -> None:
        waiting = asyncio.create_task(_expecting_an_intern(tmp_path, 60.0)._wait_for_intern())
        await asyncio.to_thread(looked.wait, 10)
        assert not waiting.done()  # it looked, found no lease, and waits
        write_lease(tmp_path, "another-run")  # another run's intern is not this run's
        looked.clear()  # the next look that sets it began after the write
        await asyncio.to_thread(looked.wait, 10)
        assert not waiting.done()
        write_lease(tmp_path, RUN_ID)
        await asyncio.wait_for(waiting, 10)

    run(scenario())


def test_an_expected_intern_that_never_comes_delays_the_run_by_the_wait_only(tmp_path, caplog):
    caplog.set_level(logging.WARNING, "mtasp.launcher")
    run(asyncio.wait_for(_expecting_an_intern(tmp_path, 0.1)._wait_for_intern(), 10))
    assert "no live intern attached within launcher.wait_for_intern_s (0.1 s)" in caplog.text


def test_trials_that_cannot_be_terminated_are_logged_with_their_ids(caplog):
    async def main():
        game = Round(retries=0)

        async def refuse(ids, hard=False):
            raise FakeRpcError(grpc.StatusCode.UNAVAILABLE, "orchestrator gone")

        game.controller.terminate_trial = refuse
        game.launcher._in_flight = {"t2", "t1"}
        await game.launcher._terminate_in_flight()

    run(main())
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert any("t1, t2" in message and "orchestrator gone" in message for message in warnings), warnings


def test_a_trial_the_orchestrator_refuses_stops_the_round_naming_it():
    async def trainer(round: Round, done: asyncio.Future) -> None:
        await asyncio.Future()  # nothing ends: the refusal alone must stop the round

    game = Round(retries=2)
    game.controller.refuse.add(E0[1])
    with pytest.raises(UserError, match=r"the orchestrator refused trial r1-e00000-0001: already used"):
        run(game.run(trainer))
    assert game.controller.started == [E0[0]]
