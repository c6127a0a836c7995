"""What the orchestrator tests share: launching, building params, controlling, reading records."""

from __future__ import annotations

import asyncio
import json
import threading
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cogment
from cogment.api import common_pb2

from mtasp.spec import cog_settings, pb
from tests.helpers.services import REPO, VENV_BIN, ServiceProcess, free_port, python_script, wait_until

HERE = Path(__file__).resolve().parent
SDK_APP = HERE / "sdk_app.py"
TRIAL_TIMEOUT_S = 30.0


@dataclass
class Orchestrator:
    process: ServiceProcess
    port: int
    status_file: Path

    @property
    def endpoint(self) -> str:
        return f"grpc://127.0.0.1:{self.port}"


def start_orchestrator(log_dir: Path, name: str = "orchestrator", *extra: str,
                       env: dict[str, str] | None = None, flags: bool = True,
                       extensions: str = "all") -> Orchestrator:
    """``mtasp services orchestrator`` on a free port, ready when the status file says R.

    With ``flags=False`` the ports and status file go in the official environment variables.
    ``extensions`` are our differences from the official orchestrator (``--mtasp_extensions``;
    "" for the official behaviour); most tests here check the embedded stack's, with all of them.
    """
    port = free_port()
    status_file = Path(log_dir) / f"{name}.status"
    settings = {"lifecycle_port": str(port), "actor_port": str(port), "status_file": str(status_file),
                "mtasp_extensions": extensions}
    variables = {"lifecycle_port": "COGMENT_LIFECYCLE_PORT", "actor_port": "COGMENT_ACTOR_PORT",
                 "status_file": "COGMENT_STATUS_FILE", "mtasp_extensions": "MTASP_ORCHESTRATOR_EXTENSIONS"}
    argv = [str(VENV_BIN / "mtasp"), "services", "orchestrator"]
    env = dict(env or {})
    if flags:
        argv += [f"--{key}={value}" for key, value in settings.items()]
    else:
        env.update({variables[key]: value for key, value in settings.items()})
    process = ServiceProcess(name, [*argv, *extra], log_dir, env=env)
    process.wait_ready(lambda: status_file.exists() and "R" in status_file.read_text())
    return Orchestrator(process, port, status_file)


@dataclass
class SdkApp:
    process: ServiceProcess
    port: int
    records: Path

    @property
    def endpoint(self) -> str:
        return f"grpc://127.0.0.1:{self.port}"


def start_sdk_app(log_dir: Path, name: str = "sdk_app", only_actors: bool = False,
                  env: dict[str, str] | None = None) -> SdkApp:
    from tests.helpers.services import port_open

    port = free_port()
    records = Path(log_dir) / f"{name}-records"
    records.mkdir(parents=True, exist_ok=True)
    argv = python_script(SDK_APP, str(port), str(records), *(["--only-actors"] if only_actors else []))
    process = ServiceProcess(name, argv, log_dir, env={"PYTHONPATH": str(REPO), **(env or {})})
    process.wait_ready(lambda: port_open(port))
    return SdkApp(process, port, records)


def join_as_client(log_dir: Path, name: str, trial_id: str, orchestrator: Orchestrator,
                   actor_name: str) -> SdkApp:
    """A process that joins ``trial_id`` as the client actor ``actor_name`` (the scripted actor)."""
    records = Path(log_dir) / f"{name}-records"
    records.mkdir(parents=True, exist_ok=True)
    argv = python_script(SDK_APP, "--join", str(records), trial_id, orchestrator.endpoint, actor_name)
    process = ServiceProcess(name, argv, log_dir, env={"PYTHONPATH": str(REPO)})
    return SdkApp(process, 0, records)


def actor(name: str, actor_class: str = "student", endpoint: str = "", script: dict | None = None,
          **fields: Any) -> common_pb2.ActorParams:
    params = common_pb2.ActorParams(name=name, actor_class=actor_class, endpoint=endpoint,
                                    implementation="scripted", **fields)
    params.config.content = pb.ActorConfig(model_id=f"model-of-{name}",
                                           task_options_json=json.dumps(script or {})).SerializeToString()
    return params


def trial_params(env_endpoint: str, actors: list[common_pb2.ActorParams], env_script: dict | None = None,
                 datalog: str = "", **fields: Any) -> common_pb2.TrialParams:
    params = common_pb2.TrialParams(**fields)
    params.environment.endpoint = env_endpoint
    params.environment.implementation = "scripted"
    params.environment.config.content = pb.EnvConfig(
        task="scripted", task_options_json=json.dumps(env_script or {})).SerializeToString()
    params.actors.extend(actors)
    if datalog:
        params.datalog.endpoint = datalog
    return params


def sdk_params(raw: common_pb2.TrialParams) -> cogment.TrialParameters:
    return cogment.TrialParameters(cog_settings, raw_params=raw)


_loop: asyncio.AbstractEventLoop | None = None


def _test_loop() -> asyncio.AbstractEventLoop:
    """One event loop for every scenario: grpc.aio does not like a new loop per test."""
    global _loop
    if _loop is None:
        _loop = asyncio.new_event_loop()
        threading.Thread(target=_loop.run_forever, name="test-loop", daemon=True).start()
    return _loop


def control(orchestrator: Orchestrator, scenario: Callable[[cogment.Controller, cogment.Context],
                                                           Awaitable[Any]], timeout: float = 60.0) -> Any:
    """Run ``scenario(controller, context)`` on the test loop (a Context needs a running loop)."""
    async def main() -> Any:
        context = cogment.Context(cog_settings=cog_settings, user_id="tests", prometheus_registry=None)
        controller = context.get_controller(cogment.Endpoint(orchestrator.endpoint))
        return await asyncio.wait_for(scenario(controller, context), timeout)
    return asyncio.run_coroutine_threadsafe(main(), _test_loop()).result(timeout + 5)


async def wait_state(controller: cogment.Controller, trial_id: str, state: cogment.TrialState,
                     timeout: float = TRIAL_TIMEOUT_S) -> None:
    """Wait (via WatchTrials) until ``trial_id`` reaches ``state``."""
    async def watch() -> None:
        async for info in controller.watch_trials(trial_state_filters=[state]):
            if info.trial_id == trial_id:
                return
    await asyncio.wait_for(watch(), timeout)


async def run_trial(controller: cogment.Controller, params: common_pb2.TrialParams, trial_id: str,
                    timeout: float = TRIAL_TIMEOUT_S,
                    while_running: Callable[[], Awaitable[Any]] | None = None) -> str:
    """Start a trial, await ``while_running()`` (if given) once started, and wait until it has ENDED."""
    watching = asyncio.create_task(wait_state(controller, trial_id, cogment.TrialState.ENDED, timeout))
    await asyncio.sleep(0)  # let the watch stream open before the trial can end
    started = await controller.start_trial(trial_id_requested=trial_id, trial_params=sdk_params(params))
    assert started == trial_id
    if while_running is not None:
        await while_running()
    await watching
    return started


def records(app: SdkApp, trial_id: str, name: str, timeout: float = 15.0) -> list[dict]:
    """The records of one component, once it wrote "done"."""
    path = app.records / trial_id / f"{name}.jsonl"

    def done() -> list[dict] | None:
        if not path.exists():
            return None
        lines = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        return lines if lines and lines[-1]["ev"] == "done" else None
    return wait_until(done, timeout, f"{name}'s records of trial {trial_id}")


def events(app: SdkApp, trial_id: str, name: str) -> list[dict]:
    return [r for r in records(app, trial_id, name) if r["ev"] == "event"]


def samples(app: SdkApp, trial_id: str) -> list[dict]:
    return [r for r in records(app, trial_id, "datalog") if r["ev"] == "sample"]


def wait_for_record(app: SdkApp, trial_id: str, name: str, predicate: Callable[[dict], bool],
                    timeout: float = 15.0) -> Callable[[], dict]:
    """A blocking wait (run it with asyncio.to_thread) for a record that matches ``predicate``."""
    path = app.records / trial_id / f"{name}.jsonl"

    def found() -> dict | None:
        if not path.exists():
            return None
        for line in path.read_text().splitlines():
            if line.strip() and predicate(json.loads(line)):
                return json.loads(line)
        return None
    return lambda: wait_until(found, timeout, f"a matching record of {name} in trial {trial_id}")


async def wait_for_tick(app: SdkApp, trial_id: str, name: str, tick: int, timeout: float = 15.0) -> dict:
    """Wait (in a thread) until ``name`` has recorded something at ``tick`` of ``trial_id``."""
    return await asyncio.to_thread(wait_for_record(app, trial_id, name, lambda r: r.get("tick") == tick,
                                                   timeout))
