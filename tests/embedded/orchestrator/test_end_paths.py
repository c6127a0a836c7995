"""The three ways a trial ends, seen by real SDK components: message orders and tick counts."""

from __future__ import annotations

from tests.embedded.orchestrator.support import (
    actor,
    control,
    events,
    run_trial,
    samples,
    trial_params,
    wait_for_tick,
)


def test_max_steps_tick_arithmetic(orchestrator, app):
    """max_steps = N: N ACTIVE action sets and an ENDING one; actors see 0..N then N+1 final."""
    n = 4
    params = trial_params(app.endpoint, [actor("alice", endpoint=app.endpoint)], max_steps=n,
                          datalog=app.endpoint)
    control(orchestrator, lambda c, _: run_trial(c, params, "max-steps"))

    env = events(app, "max-steps", "env")
    action_events = [e for e in env if e["actions"]]
    assert [e["type"] for e in action_events] == ["ACTIVE"] * n + ["ENDING"]
    assert [e["tick"] for e in action_events] == list(range(n + 1))
    assert action_events[0]["actions"] == [["ACTIVE", 0, "alice:0"]]
    assert env[-1]["type"] == "FINAL"

    alice = events(app, "max-steps", "alice")
    assert [(e["type"], e["tick"]) for e in alice] == (
        [("ACTIVE", t) for t in range(n + 1)] + [("ENDING", n + 1), ("FINAL", None)])
    assert [e["step"] for e in alice if e["step"] is not None] == list(range(n + 2))

    logged = samples(app, "max-steps")
    assert [s["tick"] for s in logged] == list(range(n + 2))
    assert [s["state"] for s in logged] == [3] * n + [4, 5]  # RUNNING.., TERMINATING, ENDED


def test_soft_terminate_ends_after_the_next_round(orchestrator, app):
    """TerminateTrial(soft) while RUNNING: LAST + an ENDING action set, final obs, FINAL."""
    params = trial_params(app.endpoint, [actor("bob", endpoint=app.endpoint)], datalog=app.endpoint)

    async def scenario(controller, _):
        async def terminate() -> None:
            await wait_for_tick(app, "soft", "env", 2)
            await controller.terminate_trial(["soft"], hard=False)
        await run_trial(controller, params, "soft", while_running=terminate)
    control(orchestrator, scenario)

    env = events(app, "soft", "env")
    types = [e["type"] for e in env if e["actions"]]
    assert len(types) >= 3
    assert types == ["ACTIVE"] * (len(types) - 1) + ["ENDING"]
    assert [e["tick"] for e in env if e["actions"]] == list(range(len(types)))
    assert env[-1]["type"] == "FINAL"
    bob = events(app, "soft", "bob")
    assert [e["type"] for e in bob] == ["ACTIVE"] * len(types) + ["ENDING", "FINAL"]
    logged = samples(app, "soft")
    assert [s["tick"] for s in logged] == list(range(len(types) + 1))
    assert any("End requested" in s["events"] for s in logged)
    assert [s["state"] for s in logged][-2:] == [4, 5]


def test_environment_ends_the_trial(orchestrator, app):
    """The env calls end() at tick 3: actors get a final obs at tick 3, everyone gets FINAL."""
    params = trial_params(app.endpoint, [actor("carol", endpoint=app.endpoint)], env_script={"end_at": 3},
                          datalog=app.endpoint)
    control(orchestrator, lambda c, _: run_trial(c, params, "env-end"))

    env = events(app, "env-end", "env")
    assert [e["type"] for e in env if e["actions"]] == ["ACTIVE"] * 3
    assert env[-1]["type"] == "FINAL"
    carol = events(app, "env-end", "carol")
    assert [(e["type"], e["tick"]) for e in carol] == [
        ("ACTIVE", 0), ("ACTIVE", 1), ("ACTIVE", 2), ("ENDING", 3), ("FINAL", None)]
    logged = samples(app, "env-end")
    assert [s["tick"] for s in logged] == [0, 1, 2, 3]
    assert "Evironment ended trial" in logged[-1]["events"]


def test_hard_terminate_ends_without_final_event(orchestrator, app):
    """TerminateTrial(hard): END with details to all; the SDK loops stop with no FINAL."""
    params = trial_params(app.endpoint, [actor("dan", endpoint=app.endpoint, script={"skip": [1]})],
                          datalog=app.endpoint)

    async def scenario(controller, _):
        async def terminate() -> None:
            await wait_for_tick(app, "hard", "dan", 1)
            await controller.terminate_trial(["hard"], hard=True)
        await run_trial(controller, params, "hard", while_running=terminate)
        [info] = await controller.get_trial_info(["hard"])
        return info
    info = control(orchestrator, scenario)

    assert info.state.name == "ENDED"
    assert [e["type"] for e in events(app, "hard", "env")] == ["ACTIVE"]  # no ENDING, no FINAL
    assert [e["type"] for e in events(app, "hard", "dan")] == ["ACTIVE", "ACTIVE"]
    logged = samples(app, "hard")
    assert "Forced termination: Externally requested" in logged[-1]["events"]
    assert logged[-1]["state"] == 5
