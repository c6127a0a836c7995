"""Official semantics (the default of ``mtasp services orchestrator``) against our extensions.

Each extension of extensions.py is checked on its official side here; its embedded side is
covered where the feature is tested (test_lifecycle, test_end_paths, test_options).
"""

from __future__ import annotations

import asyncio
import contextlib
import signal

import cogment
import grpc
import pytest

from tests.embedded.orchestrator.support import (
    actor,
    control,
    sdk_params,
    start_orchestrator,
    start_sdk_app,
    trial_params,
    wait_for_tick,
    wait_state,
)
from tests.helpers.services import VENV_BIN, ServiceProcess

QUIET_S = 5.0  # well past the trials' max_inactivity (2 s) and a sweep period (1 s)


def test_a_refused_trial_stays_initializing_and_holds_its_id(logs, app):
    orchestrator = start_orchestrator(logs, "orchestrator-official-refusal", extensions="")
    bad = trial_params(app.endpoint, [])
    good = trial_params(app.endpoint, [actor("a", endpoint=app.endpoint)], max_steps=1)

    async def scenario(controller, _):
        with pytest.raises(grpc.aio.AioRpcError, match="No Actor defined in parameters"):
            await controller.start_trial(trial_id_requested="held", trial_params=sdk_params(bad))
        again = await controller.start_trial(trial_id_requested="held", trial_params=sdk_params(good))
        [info] = await controller.get_trial_info(["held"])
        return again, info.state
    try:
        assert control(orchestrator, scenario) == ("", cogment.TrialState.INITIALIZING)
    finally:
        orchestrator.process.stop()


def _lose_the_environment(logs, name: str, extensions: str):
    """A trial whose environment process dies mid-trial; what the orchestrator does then."""
    orchestrator = start_orchestrator(logs, f"orchestrator-{name}", "--gc_frequency=1", extensions=extensions)
    env_app = start_sdk_app(logs, f"sdk_app-env-{name}")
    actors = start_sdk_app(logs, f"sdk_app-actors-{name}", only_actors=True)
    params = trial_params(env_app.endpoint, [actor("a", endpoint=actors.endpoint)], max_inactivity=2)

    async def scenario(controller, _):
        watch = asyncio.create_task(wait_state(controller, f"orphan-{name}", cogment.TrialState.ENDED,
                                               timeout=QUIET_S))
        await asyncio.sleep(0)
        await controller.start_trial(trial_id_requested=f"orphan-{name}", trial_params=sdk_params(params))
        await wait_for_tick(actors, f"orphan-{name}", "a", 2)
        env_app.process.signal(signal.SIGKILL)
        # Returns on ENDED or after QUIET_S (the SDK's watch swallows the timeout's cancellation).
        with contextlib.suppress(TimeoutError):
            await watch
        [info] = await controller.get_trial_info([f"orphan-{name}"])
        ended_alone = info.state == cogment.TrialState.ENDED
        # A trial start runs the garbage collection (gc_frequency 1), which ends stale trials;
        # even one refused afterwards.
        with pytest.raises(grpc.aio.AioRpcError, match="No Actor defined"):
            await controller.start_trial(trial_id_requested=f"trigger-{name}",
                                         trial_params=sdk_params(trial_params(actors.endpoint, [])))
        infos = await controller.get_trial_info([f"orphan-{name}"])
        return ended_alone, infos[0].state if infos else "purged"  # an ENDED trial is collected
    try:
        return control(orchestrator, scenario)
    finally:
        for process in (orchestrator.process, env_app.process, actors.process):
            process.stop()


def test_a_lost_environment_is_left_to_max_inactivity_checked_when_a_trial_starts(logs):
    ended_alone, state = _lose_the_environment(logs, "official", extensions="")
    assert not ended_alone  # official: no hard end on the disconnect, no sweep between starts
    assert state == cogment.TrialState.ENDED  # the next trial start found it stale


@pytest.mark.parametrize("extensions", ["environment_disconnect", "stale_sweep"])
def test_our_extensions_end_the_orphaned_trial_by_themselves(logs, extensions):
    ended_alone, state = _lose_the_environment(logs, extensions, extensions=extensions)
    assert ended_alone
    assert state == "purged"


def test_an_unknown_extension_is_refused_naming_it(tmp_path):
    process = ServiceProcess("orchestrator-bad-extension", [
        str(VENV_BIN / "mtasp"), "services", "orchestrator", "--lifecycle_port=1", "--actor_port=1",
        "--mtasp_extensions=stale_sweep,teleport"], tmp_path)
    assert process.wait_exit(30) == 2
    assert "--mtasp_extensions: unknown teleport (known: all, stale_sweep" in process.log_text()


def test_the_launchers_inactivity_watch_ends_a_trial_the_official_orchestrator_leaves(logs, app):
    from mtasp.app.orchestrator.launcher import InactivityWatch

    orchestrator = start_orchestrator(logs, "orchestrator-official-stuck", extensions="")
    # The actor never acts at tick 1 and there is no response timeout: the trial waits forever.
    params = trial_params(app.endpoint, [actor("a", endpoint=app.endpoint, script={"skip": [1]})],
                          max_inactivity=1)

    async def scenario(controller, _):
        ended = asyncio.create_task(wait_state(controller, "stuck", cogment.TrialState.ENDED, timeout=30))
        await asyncio.sleep(0)
        await controller.start_trial(trial_id_requested="stuck", trial_params=sdk_params(params))
        await wait_for_tick(app, "stuck", "a", 1)
        watch = InactivityWatch(controller, {"stuck"}, max_inactivity_s=1.0)
        await watch.check()  # first sight: tick 1, now
        [info] = await controller.get_trial_info(["stuck"])
        assert info.state == cogment.TrialState.RUNNING  # no sweep: the official orchestrator waits
        await asyncio.sleep(1.5)  # past max_inactivity, with no progress
        await watch.check()
        await ended
        [info] = await controller.get_trial_info(["stuck"])
        return watch.terminated, info.state
    try:
        assert control(orchestrator, scenario) == (1, cogment.TrialState.ENDED)
    finally:
        orchestrator.process.stop()
