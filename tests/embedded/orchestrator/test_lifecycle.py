"""TrialLifecycleSP: starting (and refusing) trials, inspecting them, the datalog, many trials."""

from __future__ import annotations

import asyncio

import cogment
import grpc
import pytest
from cogment.api import common_pb2, orchestrator_pb2, orchestrator_pb2_grpc

from tests.embedded.orchestrator.support import (
    actor,
    control,
    events,
    records,
    run_trial,
    samples,
    sdk_params,
    trial_params,
    wait_for_tick,
    wait_state,
)


def _bad_params(app) -> dict[str, tuple[common_pb2.TrialParams, str]]:
    def with_actors(*actors):
        return trial_params(app.endpoint, list(actors))
    return {
        "no actors": (with_actors(), "[No Actor defined in parameters]"),
        "duplicate names": (with_actors(actor("twin", endpoint=app.endpoint),
                                        actor("twin", endpoint=app.endpoint)),
                            "[Actor name is not unique [twin]]"),
        "unknown scheme": (with_actors(actor("a", endpoint="http://127.0.0.1:1")),
                           "[Actor [a] endpoint error: [Unknown endpoint scheme (must be 'grpc' or "
                           "'cogment'): [http://127.0.0.1:1]]]"),
        "no class": (with_actors(actor("a", actor_class="", endpoint=app.endpoint)),
                     "[Actor [a] not fully defined in parameters"),
        "named like the env": (with_actors(actor("env", endpoint=app.endpoint)),
                               "[Actor name cannot be the same as environment name [env]]"),
    }


@pytest.mark.parametrize("case", ["no actors", "duplicate names", "unknown scheme", "no class",
                                  "named like the env"])
def test_malformed_params_are_refused(orchestrator, app, case):
    params, expected = _bad_params(app)[case]

    async def scenario(controller, _):
        with pytest.raises(grpc.aio.AioRpcError) as refused:
            await controller.start_trial(trial_id_requested=f"bad-{case}", trial_params=sdk_params(params))
        # the orchestrator keeps serving: the same id is free, and a good trial runs
        good = trial_params(app.endpoint, [actor("ok", endpoint=app.endpoint)], max_steps=1)
        await run_trial(controller, good, f"bad-{case}")
        return refused.value
    error = control(orchestrator, scenario)
    assert error.code() == grpc.StatusCode.UNKNOWN
    assert error.details().startswith("TrialLifecycleSP/StartTrial failure: " + expected)


def test_duplicate_id_gets_an_empty_id_and_trial_info(orchestrator, app):
    params = trial_params(app.endpoint, [actor("a", "teacher", endpoint=app.endpoint, script={"skip": [0]})],
                          properties={"purpose": "info"})

    async def scenario(controller, _):
        first = await controller.start_trial(trial_id_requested="dup", trial_params=sdk_params(params))
        second = await controller.start_trial(trial_id_requested="dup", trial_params=sdk_params(params))
        actors = await controller.get_actors("dup")
        await wait_for_tick(app, "dup", "a", 0)
        [info] = await controller.get_trial_info(["dup"])
        everything = await controller.get_trial_info([])
        versions = await controller.get_remote_versions()
        await controller.terminate_trial(["dup", "no-such-trial"], hard=True)
        await wait_state(controller, "dup", cogment.TrialState.ENDED)
        return first, second, actors, info, everything, versions
    first, second, actors, info, everything, versions = control(orchestrator, scenario)
    assert (first, second) == ("dup", "")
    assert [(a.actor_name, a.actor_class_name) for a in actors] == [("a", "teacher")]
    assert info.state == cogment.TrialState.RUNNING
    assert info.env_name == "env"
    assert info.tick_id == 0
    assert dict(info.properties) == {"purpose": "info"}
    assert info.duration > 0
    assert "dup" in [i.trial_id for i in everything]
    assert versions["cogment"] == "2.22.0"


def test_raw_rpcs_metadata_and_status(orchestrator):
    async def scenario(_controller, _context):
        async with grpc.aio.insecure_channel(f"127.0.0.1:{orchestrator.port}") as channel:
            lifecycle = orchestrator_pb2_grpc.TrialLifecycleSPStub(channel)
            with pytest.raises(grpc.aio.AioRpcError) as no_id:
                await lifecycle.TerminateTrial(orchestrator_pb2.TerminateTrialRequest())
            status = await lifecycle.Status(common_pb2.StatusRequest(names=["*"]))
            client_actor = orchestrator_pb2_grpc.ClientActorSPStub(channel)
            client_status = await client_actor.Status(common_pb2.StatusRequest(names=["overall_load"]))
            call = client_actor.RunTrial(metadata=(("trial-id", "no-such-trial"),))

            async def write_then_read() -> None:  # the write may see the error first
                await call.write(common_pb2.ActorRunTrialOutput(state=common_pb2.NORMAL))
                await call.read()

            with pytest.raises(grpc.aio.AioRpcError) as unknown:
                await write_then_read()
            return no_id.value, status, client_status, unknown.value
    no_id, status, client_status, unknown = control(orchestrator, scenario)
    assert no_id.details() == "TrialLifecycleSP/TerminateTrial failure: [No 'trial-id' key in metadata]"
    assert dict(status.statuses) == {"overall_load": "0"} == dict(client_status.statuses)
    assert unknown.details() == "ClientActorSP::RunTrial failure: [Unknown trial for actor to join]"


def test_datalog_buffering_and_excluded_fields(orchestrator, app):
    params = trial_params(app.endpoint, [actor("a", endpoint=app.endpoint)], max_steps=2,
                          datalog=app.endpoint, nb_buffered_ticks=3)
    params.datalog.exclude_fields.extend(["Observations", "rewards"])

    async def scenario(controller, _):
        await run_trial(controller, params, "excluded")
    control(orchestrator, scenario)
    logged = records(app, "excluded", "datalog")
    assert logged[0]["ev"] == "params"
    assert logged[0]["user_id"] == "tests"
    assert logged[0]["nb_buffered_ticks"] == 3
    assert logged[0]["max_steps"] == 2
    sampled = [r for r in logged if r["ev"] == "sample"]
    assert [s["tick"] for s in sampled] == [0, 1, 2, 3]
    assert not any(s["has_obs"] for s in sampled)
    assert all(s["has_info"] for s in sampled)
    assert all(len(s["actions"]) == 1 for s in sampled)
    assert sampled[-1]["actions"] == [[-2, ""]]  # no action after the final observation


def test_oversized_observation_ends_the_trial(orchestrator, app):
    """An env message over 4 MiB fails its stream (RESOURCE_EXHAUSTED) and hard-ends the trial."""
    params = trial_params(app.endpoint, [actor("a", endpoint=app.endpoint)], env_script={"oversize_at": 2},
                          datalog=app.endpoint)

    async def scenario(controller, _):
        await run_trial(controller, params, "oversized")
        ok = trial_params(app.endpoint, [actor("a", endpoint=app.endpoint)], max_steps=1)
        await run_trial(controller, ok, "after-oversized")
    control(orchestrator, scenario)
    [event] = [e for s in samples(app, "oversized") for e in s["events"] if e.startswith("Forced")]
    assert event.startswith("Forced termination: Environment [env] stream failure [RESOURCE_EXHAUSTED")
    assert events(app, "after-oversized", "a")[-1]["type"] == "FINAL"


def test_twenty_concurrent_trials(orchestrator, app):
    """20 trials at once on one env server and one actor server, each with its own ticks."""
    ids = [f"many-{i}" for i in range(20)]

    async def scenario(controller, _):
        trials = []
        for i, trial_id in enumerate(ids):
            params = trial_params(app.endpoint, [actor("a", endpoint=app.endpoint),
                                                 actor("b", "teacher", endpoint=app.endpoint)],
                                  max_steps=5 + i % 4, datalog=app.endpoint)
            trials.append(run_trial(controller, params, trial_id, timeout=60))
        await asyncio.gather(*trials)
    control(orchestrator, scenario, timeout=90)
    for i, trial_id in enumerate(ids):
        n = 5 + i % 4
        assert [s["tick"] for s in samples(app, trial_id)] == list(range(n + 2))
        b_events = events(app, trial_id, "b")
        assert [e["tick"] for e in b_events][:-1] == list(range(n + 2))
        assert b_events[-1]["type"] == "FINAL"
