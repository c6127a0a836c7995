"""``mtasp services orchestrator``: official flags and variables, status file, signals, GC, metrics."""

from __future__ import annotations

import asyncio
import signal
import subprocess
import urllib.request

import cogment
import grpc
import pytest

from mtasp.spec import pb
from tests.embedded.orchestrator.support import (
    actor,
    control,
    events,
    records,
    run_trial,
    samples,
    sdk_params,
    start_orchestrator,
    trial_params,
    wait_for_tick,
    wait_state,
)
from tests.helpers.services import VENV_BIN, free_port


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_hard_ends_running_trials_and_writes_the_terminated_status(logs, app, sig):
    orchestrator = start_orchestrator(logs, f"orchestrator-{sig.name}")
    trial_id = f"stopped-by-{sig.name}"
    params = trial_params(app.endpoint, [actor("a", endpoint=app.endpoint, script={"skip": [1]})],
                          datalog=app.endpoint)

    async def scenario(controller, _):
        await controller.start_trial(trial_id_requested=trial_id, trial_params=sdk_params(params))
        await wait_for_tick(app, trial_id, "a", 1)
    control(orchestrator, scenario)
    orchestrator.process.signal(sig)
    assert orchestrator.process.wait_exit(20) == 0
    assert orchestrator.status_file.read_text() == "IRT"
    assert [e["type"] for e in events(app, trial_id, "a")] == ["ACTIVE", "ACTIVE"]  # END, no FINAL
    assert "Forced termination: Orchestrator shutting down" in samples(app, trial_id)[-1]["events"]


def test_environment_variables_params_file_and_pre_trial_hooks(logs, app, tmp_path):
    params_file = tmp_path / "params.yaml"
    params_file.write_text(f"""
trial_params:
  max_steps: 50
  environment:
    endpoint: {app.endpoint}
    implementation: scripted
  actors:
    - name: hooked
      actor_class: student
      endpoint: {app.endpoint}
      implementation: scripted
""")
    orchestrator = start_orchestrator(logs, "orchestrator-hooks", flags=False, env={
        "COGMENT_DEFAULT_PARAMS_FILE": str(params_file), "COGMENT_PRE_TRIAL_HOOKS": app.endpoint})
    assert orchestrator.process.argv[-1] == "orchestrator"  # everything came from the environment

    async def scenario(controller, _):
        watch = asyncio.create_task(wait_state(controller, "hooked", cogment.TrialState.ENDED))
        await asyncio.sleep(0)
        started = await controller.start_trial(pb.TrialConfig(run_id="run-7"), trial_id_requested="hooked")
        await watch
        [info] = await controller.get_trial_info(["hooked"])
        with pytest.raises(grpc.aio.AioRpcError) as refused:
            await controller.start_trial(pb.TrialConfig(run_id="fail"), trial_id_requested="hook-fails")
        return started, info, refused.value
    try:
        started, info, refused = control(orchestrator, scenario)
    finally:
        orchestrator.process.stop()
    assert started == "hooked"
    assert dict(info.properties) == {"hooked_by": "tests", "run_id": "run-7"}
    hooked = events(app, "hooked", "hooked")
    assert [e["tick"] for e in hooked if e["type"] == "ACTIVE"] == [0, 1, 2, 3]  # the hook set max_steps=3
    assert refused.details().startswith("TrialLifecycleSP/StartTrial failure: [Pre-trial hook failure [")


def test_gc_frequency_max_inactivity_and_prometheus(logs, app):
    metrics_port = free_port()
    orchestrator = start_orchestrator(logs, "orchestrator-gc", "--gc_frequency=2",
                                      f"--prometheus_port={metrics_port}")
    stuck = trial_params(app.endpoint, [actor("a", endpoint=app.endpoint, script={"skip": [0]})],
                         max_inactivity=1, datalog=app.endpoint)
    quick = trial_params(app.endpoint, [actor("a", endpoint=app.endpoint)], max_steps=1)

    async def scenario(controller, _):
        await run_trial(controller, stuck, "stale")  # ends when found inactive for over 1 s
        await run_trial(controller, quick, "quick")  # 2nd start: GC purges "stale"
        known_after_gc = [i.trial_id for i in await controller.get_trial_info([])]
        again = await controller.start_trial(trial_id_requested="stale", trial_params=sdk_params(quick))
        await wait_state(controller, "stale", cogment.TrialState.ENDED)
        return known_after_gc, again
    try:
        known_after_gc, again = control(orchestrator, scenario)
        url = f"http://127.0.0.1:{metrics_port}/metrics"
        metrics = urllib.request.urlopen(url, timeout=5).read().decode()
    finally:
        orchestrator.process.stop()
    stale_events = [e for s in samples(app, "stale") for e in s["events"]]
    assert "Forced termination: The trial was inactive for too long" in stale_events
    assert "stale" not in known_after_gc
    assert "quick" in known_after_gc
    assert again == "stale"  # the purged id can be used again
    assert "orchestrator_trial_duration_seconds_count 3.0" in metrics
    assert "orchestrator_tick_duration_seconds_count" in metrics
    assert records(app, "stale", "datalog")[0]["ev"] == "params"


@pytest.mark.parametrize(("argv", "message"), [
    (["--private_key=key.pem"], "--private_key is not supported"),
    (["--params=/no/such/file.yaml"], "--params: cannot read /no/such/file.yaml"),
    (["--pre_trial_hooks=http://h:1"], "Unknown endpoint scheme"),
])
def test_bad_command_lines_say_what_is_wrong(argv, message):
    port = free_port()
    result = subprocess.run([str(VENV_BIN / "mtasp"), "services", "orchestrator", f"--lifecycle_port={port}",
                             f"--actor_port={port}", *argv], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert message in result.stderr
