"""Response timeouts, optional actors, disconnects, init failures and client actors."""

from __future__ import annotations

import cogment
import pytest

from mtasp.spec import pb
from tests.embedded.orchestrator.support import (
    actor,
    control,
    events,
    join_as_client,
    records,
    run_trial,
    samples,
    start_sdk_app,
    trial_params,
    wait_for_tick,
)
from tests.helpers.services import free_port


def _default_action(params, content: bytes):
    params.default_action.content = pb.Action(values=content).SerializeToString()
    return params


def test_optional_actors_that_time_out(orchestrator, app):
    """Late optional actors: the default action (DEFAULT in the sample) or nothing (UNAVAILABLE)."""
    actors = [_default_action(actor("with_default", endpoint=app.endpoint, script={"skip": [1]},
                                    optional=True, response_timeout=0.3), b"fallback"),
              actor("without_default", endpoint=app.endpoint, script={"skip": [1]}, optional=True,
                    response_timeout=0.3),
              actor("steady", endpoint=app.endpoint)]
    params = trial_params(app.endpoint, actors, max_steps=3, datalog=app.endpoint)
    control(orchestrator, lambda c, _: run_trial(c, params, "optional-timeouts"))

    env_ticks = [e for e in events(app, "optional-timeouts", "env") if e["actions"]]
    assert env_ticks[1]["actions"] == [["ACTIVE", 1, "fallback"], ["UNAVAILABLE", 1, None],
                                       ["ACTIVE", 1, "steady:1"]]
    assert env_ticks[2]["actions"][0] == ["ACTIVE", 2, "with_default:2"]
    sample1 = samples(app, "optional-timeouts")[1]
    assert sample1["default"] == [0]
    assert sample1["unavailable"] == [1]
    assert [a[0] for a in sample1["actions"]] == [-2, -2, 1]
    assert len(env_ticks) == 4  # the trial went on to max_steps


def _forced_termination(app, trial_id: str) -> list[str]:
    return [e for s in samples(app, trial_id) for e in s["events"] if e.startswith("Forced termination")]


def test_required_actor_that_times_out_ends_the_trial(orchestrator, app):
    params = trial_params(app.endpoint, [actor("slow", endpoint=app.endpoint, script={"skip": [1]},
                                               response_timeout=0.3)], datalog=app.endpoint)
    control(orchestrator, lambda c, _: run_trial(c, params, "required-timeout"))
    assert _forced_termination(app, "required-timeout") == [
        "Forced termination: Action processing requirement failure "
        "[Required actors [slow] unavailable at tick [1]]"]
    assert [e["type"] for e in events(app, "required-timeout", "slow")] == ["ACTIVE", "ACTIVE"]


@pytest.mark.parametrize("optional", [False, True], ids=["required", "optional"])
def test_actor_process_killed(orchestrator, app, logs, optional):
    """Kill the actor's process mid-trial: required ends the trial, optional is left out."""
    victim_app = start_sdk_app(logs, f"victim-{optional}", only_actors=True)
    trial_id = f"killed-{optional}"
    actors = [actor("victim", endpoint=victim_app.endpoint, script={"skip": [2]}, optional=optional),
              actor("survivor", endpoint=app.endpoint)]
    params = trial_params(app.endpoint, actors, datalog=app.endpoint, max_steps=5)

    async def scenario(controller, _):
        async def kill_victim() -> None:
            await wait_for_tick(victim_app, trial_id, "victim", 2)
            victim_app.process.kill()
        await run_trial(controller, params, trial_id, while_running=kill_victim)
    try:
        control(orchestrator, scenario)
    finally:
        victim_app.process.stop()

    logged = samples(app, trial_id)
    if optional:
        assert _forced_termination(app, trial_id) == []
        assert [s["tick"] for s in logged] == list(range(7))
        assert all(s["unavailable"] == [0] for s in logged[2:6])
        assert [e["type"] for e in events(app, trial_id, "survivor")][-1] == "FINAL"
    else:
        assert _forced_termination(app, trial_id) == [
            "Forced termination: Action processing requirement failure "
            "[Required actors [victim] unavailable at tick [2]]"]


@pytest.mark.parametrize("optional", [False, True], ids=["required", "optional"])
def test_client_actor_process_killed(orchestrator, app, logs, optional):
    """kill -9 of a joined client actor while the trial waits on it: it is disengaged at once."""
    trial_id = f"client-killed-{optional}"
    actors = [actor("victim", endpoint="cogment://client", script={"skip": [2]}, optional=optional),
              actor("survivor", endpoint=app.endpoint)]
    params = trial_params(app.endpoint, actors, datalog=app.endpoint, max_steps=5)
    clients = []

    async def scenario(controller, _):
        async def join_then_kill() -> None:
            clients.append(join_as_client(logs, f"client-{optional}", trial_id, orchestrator, "victim"))
            await wait_for_tick(clients[0], trial_id, "victim", 2)
            clients[0].process.kill()
        await run_trial(controller, params, trial_id, while_running=join_then_kill)
    try:
        control(orchestrator, scenario)
    finally:
        for client in clients:
            client.process.stop()

    if optional:
        assert _forced_termination(app, trial_id) == []
        logged = samples(app, trial_id)
        assert [s["tick"] for s in logged] == list(range(7))
        assert all(s["unavailable"] == [0] for s in logged[2:6])
    else:
        assert _forced_termination(app, trial_id) == [
            "Forced termination: Action processing requirement failure "
            "[Required actors [victim] unavailable at tick [2]]"]


def test_actor_crashing_during_init(orchestrator, app):
    params = trial_params(app.endpoint, [actor("crasher", endpoint=app.endpoint,
                                               script={"crash_on_init": True})], datalog=app.endpoint)
    control(orchestrator, lambda c, _: run_trial(c, params, "init-crash"))
    assert _forced_termination(app, "init-crash") == ["Forced termination: Failed to initialize all actors"]
    assert not (app.records / "init-crash" / "env.jsonl").exists()  # the env was never started


def test_unreachable_environment(orchestrator, app):
    params = trial_params(f"grpc://127.0.0.1:{free_port()}", [actor("a", endpoint=app.endpoint)],
                          datalog=app.endpoint)
    control(orchestrator, lambda c, _: run_trial(c, params, "no-env"))
    assert _forced_termination(app, "no-env") == ["Forced termination: Failed to initialize environment"]
    assert [e["type"] for e in events(app, "no-env", "a")] == []  # initialised, then END, no event


@pytest.mark.parametrize("optional", [False, True], ids=["required", "optional"])
def test_client_slot_nobody_joins(orchestrator, app, optional):
    trial_id = f"nobody-joins-{optional}"
    actors = [actor("ghost", endpoint="cogment://client", optional=optional, initial_connection_timeout=0.3),
              actor("present", endpoint=app.endpoint)]
    params = trial_params(app.endpoint, actors, datalog=app.endpoint, max_steps=2)
    control(orchestrator, lambda c, _: run_trial(c, params, trial_id))
    if optional:
        assert _forced_termination(app, trial_id) == []
        assert all(s["unavailable"] == [0] for s in samples(app, trial_id)[:3])
    else:
        assert _forced_termination(app, trial_id) == ["Forced termination: Failed to initialize all actors"]


def test_client_actor_joins_by_class(orchestrator, app):
    """A client actor (the SDK's join_trial, in this process) takes the slot and plays to the end."""
    params = trial_params(app.endpoint, [actor("service", endpoint=app.endpoint),
                                         actor("player", "teacher", endpoint="cogment://client")],
                          max_steps=3, datalog=app.endpoint)
    seen: list[tuple[str, int | None]] = []

    async def client(session):
        session.start()
        async for event in session.all_events():
            seen.append((event.type.name, event.observation.tick_id if event.observation else None))
            if event.type == cogment.EventType.ACTIVE and event.observation:
                session.do_action(pb.Action(values=f"player:{event.observation.tick_id}".encode()))

    async def scenario(controller, context):
        context.register_actor(client, "client-impl", ["teacher"])
        endpoint = cogment.Endpoint(orchestrator.endpoint)

        async def join() -> None:
            await context.join_trial("client-join", endpoint, actor_class="teacher")
        await run_trial(controller, params, "client-join", while_running=join)
    control(orchestrator, scenario)

    assert seen == [("ACTIVE", t) for t in range(4)] + [("ENDING", 4), ("FINAL", None)]
    env_ticks = [e for e in events(app, "client-join", "env") if e["actions"]]
    assert [a[2] for a in env_ticks[0]["actions"]] == ["service:0", "player:0"]
    assert records(app, "client-join", "datalog")[0]["actors"] == ["service", "player"]
