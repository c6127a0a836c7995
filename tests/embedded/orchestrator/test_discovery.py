"""``cogment://discover`` endpoints, resolved by the orchestrator through ``--directory_endpoint``.

The SDK app registers itself in a real directory (``COGMENT_DIRECTORY_ENDPOINT``, the SDK's
own ``serve_all_registered``); the orchestrator finds the environment, the actors, the datalog
and the pre-trial hook there, registers itself, and refuses (never hangs) a trial whose
services it cannot find or whose directory has gone.
"""

from __future__ import annotations

import asyncio
import signal

import cogment
import grpc
import pytest
from cogment.api import common_pb2

from mtasp.spec import cog_settings, pb
from tests.embedded.directory.support import start_directory
from tests.embedded.orchestrator.support import (
    actor,
    control,
    records,
    run_trial,
    samples,
    sdk_params,
    start_orchestrator,
    start_sdk_app,
    trial_params,
    wait_for_tick,
    wait_state,
)
from tests.helpers.services import wait_until


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    logs = tmp_path_factory.mktemp("discovery-logs")
    directory = start_directory(logs)
    app = start_sdk_app(logs, "sdk_app-registered", env={"COGMENT_DIRECTORY_ENDPOINT": directory.endpoint})
    wait_until(lambda: "[6] Services found" in directory.inquire(), 30, "the SDK app's 6 registrations")
    params = logs / "params.yaml"
    params.write_text("trial_params:\n  environment: {implementation: scripted}\n"
                      "  actors: [{name: hooked, actor_class: student, implementation: scripted}]\n")
    orchestrator = start_orchestrator(logs, "orchestrator-discovering",
                                      f"--directory_endpoint={directory.endpoint}",
                                      "--directory_registration_host=127.0.0.1",
                                      "--pre_trial_hooks=cogment://discover", f"--params={params}")
    yield directory, app, orchestrator
    orchestrator.process.stop()
    app.process.stop()
    directory.process.stop()


def test_environment_actors_and_datalog_are_discovered(stack):
    _directory, app, orchestrator = stack
    params = trial_params("", [actor("by-context"),  # empty: cogment://discover + class + implementation
                               actor("by-path", actor_class="teacher",
                                     endpoint="cogment://discover/actor?__actor_class=teacher")],
                          datalog="cogment://discover", max_steps=3)

    async def scenario(controller, _):
        await run_trial(controller, params, "discovered")
    control(orchestrator, scenario)
    assert next(r["ev"] for r in records(app, "discovered", "env")) == "init"
    assert records(app, "discovered", "by-path")[0]["actor_class"] == "teacher"
    assert records(app, "discovered", "by-context")[-1]["ev"] == "done"
    assert len(samples(app, "discovered")) == 5  # max_steps + 2: the datalog got the whole trial


def test_pre_trial_hook_is_discovered_and_the_orchestrator_registered_itself(stack):
    directory, _app, orchestrator = stack
    for kind in ("lifecycle", "actservice"):
        assert f"Endpoint [grpc://127.0.0.1:{orchestrator.port}]" in directory.inquire(f"--type={kind}")

    async def through_the_directory() -> common_pb2.TrialInfo:
        # The SDK's own discovery: a controller from cogment://discover (the lifecycle registration).
        context = cogment.Context(cog_settings=cog_settings, user_id="tests", prometheus_registry=None,
                                  directory_endpoint=cogment.Endpoint(directory.endpoint))
        controller = await context.get_controller()
        watch = asyncio.create_task(wait_state(controller, "hooked-discovered", cogment.TrialState.ENDED))
        await asyncio.sleep(0)
        await controller.start_trial(pb.TrialConfig(run_id="run-9"), trial_id_requested="hooked-discovered")
        await watch
        [info] = await controller.get_trial_info(["hooked-discovered"])
        return info
    info = control(orchestrator, lambda *_: through_the_directory())
    assert dict(info.properties) == {"hooked_by": "tests", "run_id": "run-9"}  # the hook ran
    assert info.tick_id == 4  # the hook's max_steps of 3


@pytest.mark.parametrize(("where", "endpoint", "expected"), [
    ("actor", "", "Actor [lost] endpoint error: [No service found in directory for [cogment://discover]"
                  " (actor, __actor_class=student, __implementation=nowhere)]"),
    ("actor", "cogment://discover/datastore",
     "Actor [lost] endpoint error: [The orchestrator does not connect to 'datastore' services:"
     " [cogment://discover/datastore]]"),
    ("datalog", "cogment://discover/datalog?zone=mars",
     "Datalog endpoint error: [No service found in directory for [cogment://discover/datalog?zone=mars]"
     " (datalog, zone=mars)]"),
])
def test_an_unknown_service_refuses_the_trial_naming_the_query(stack, where, endpoint, expected):
    _directory, app, orchestrator = stack
    lost = actor("lost", endpoint=endpoint if where == "actor" else app.endpoint)
    lost.implementation = "nowhere" if where == "actor" else "scripted"
    params = trial_params(app.endpoint, [lost], datalog=endpoint if where == "datalog" else "")

    async def scenario(controller, _):
        with pytest.raises(grpc.aio.AioRpcError) as refused:
            await controller.start_trial(trial_id_requested="lost", trial_params=sdk_params(params))
        return refused.value
    error = control(orchestrator, scenario, timeout=30)
    assert error.details().startswith(f"TrialLifecycleSP/StartTrial failure: [{expected}")


def test_a_directory_that_goes_away_leaves_running_trials_alone(tmp_path):
    directory = start_directory(tmp_path, "directory-doomed")
    app = start_sdk_app(tmp_path, "sdk_app-doomed", env={"COGMENT_DIRECTORY_ENDPOINT": directory.endpoint})
    orchestrator = start_orchestrator(tmp_path, "orchestrator-doomed",
                                      f"--directory_endpoint={directory.endpoint}")
    try:
        wait_until(lambda: "[1] Services found" in directory.inquire("--type=environment"), 30,
                   "the SDK app's registrations")
        params = trial_params("", [actor("a")], max_steps=1000)
        still_running = []

        async def scenario(controller, _):
            async def lose_the_directory():
                await wait_for_tick(app, "survivor", "a", 2)
                directory.process.signal(signal.SIGKILL)
                await asyncio.to_thread(directory.process.wait_exit, 10)
                [info] = await controller.get_trial_info(["survivor"])
                still_running.append(info.state == cogment.TrialState.RUNNING)
            await run_trial(controller, params, "survivor", while_running=lose_the_directory)
            with pytest.raises(grpc.aio.AioRpcError) as refused:
                await controller.start_trial(trial_id_requested="orphan", trial_params=sdk_params(params))
            return refused.value
        error = control(orchestrator, scenario)
        assert still_running == [True]  # the directory went away in the middle of the trial
        assert [r["ev"] for r in records(app, "survivor", "env")][-1] == "done"
        assert records(app, "survivor", "a")[-2]["type"] == "FINAL"  # ended normally, at max_steps
        assert "Environment [env] endpoint error: [Failed to inquire from directory" in error.details()
    finally:
        orchestrator.process.stop()
        app.process.stop()
        directory.process.stop()
