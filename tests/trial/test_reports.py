"""Trial reports: the trainer's cumulative report, and the launcher's follower of it."""

from __future__ import annotations

import asyncio

from mtasp.trial.reports import (
    LostTrial,
    ReportFollower,
    TrialReport,
    publish_report,
    reports_model,
    termination_reason,
)
from tests.helpers.fakes import FakeRegistry, FakeRpcError

LOST = LostTrial("r1-e00000-0001", "train", 0, 1, "Environment [env] stream failure")


def run(coroutine, timeout_s: float = 5.0):
    return asyncio.run(asyncio.wait_for(coroutine, timeout_s))


def test_a_report_survives_its_registry_properties():
    report = TrialReport([LOST], ["2/student"])
    assert TrialReport.from_properties(report.to_properties()) == report
    assert TrialReport.from_properties({}) == TrialReport()


def test_the_termination_reason_is_read_from_the_orchestrators_event():
    assert termination_reason(["x", "Forced termination: Environment [env] stream failure"]) == (
        "Environment [env] stream failure")
    assert termination_reason(["Forced termination"]) == "Forced termination"
    assert termination_reason(None) is None
    assert termination_reason(["other"]) is None


def test_the_follower_waits_for_the_trials_it_is_asked_about():
    async def main():
        registry = FakeRegistry()
        follower = ReportFollower(registry, "r1")
        follower.start()
        waiting = asyncio.create_task(follower.lost_among({LOST.trial_id}))
        await publish_report(registry, "r1", TrialReport([LostTrial("other", "train", 0, 0, "x")]))
        await asyncio.sleep(0.01)
        assert not waiting.done()  # someone else's trial
        await publish_report(registry, "r1", TrialReport([LostTrial("other", "train", 0, 0, "x"), LOST]))
        lost = await waiting
        evaluated = await asyncio.wait_for(follower.wait(lambda r: r.evaluated or [True]), 1.0)
        await follower.close()
        return lost, evaluated

    lost, evaluated = run(main())
    assert lost == [LOST]
    assert evaluated == [True]


def test_the_follower_sees_a_report_published_before_it_started():
    async def main():
        registry = FakeRegistry()
        await publish_report(registry, "r1", TrialReport(evaluated=["3/student"]))
        follower = ReportFollower(registry, "r1")
        follower.start()
        keys = await follower.wait(lambda report: report.evaluated)
        await follower.close()
        return keys

    assert run(main()) == ["3/student"]


def test_a_broken_stream_stops_following_and_keeps_the_last_report(caplog):
    async def main():
        registry = FakeRegistry()
        follower = ReportFollower(registry, "r1")
        follower.start()
        await publish_report(registry, "r1", TrialReport([LOST]))
        await follower.wait(lambda report: report.lost)
        registry.break_stream(reports_model("r1"), FakeRpcError())
        await asyncio.wait_for(follower._task, 1.0)
        await follower.close()
        return follower.latest

    assert run(main()).lost == [LOST]
    assert "stopped following r1.trials" in caplog.text
