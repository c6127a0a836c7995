"""``mtasp services trial_datastore`` through the SDK's own ``Context.get_datastore`` API, unchanged.

Real processes over 127.0.0.1: the embedded orchestrator runs scripted SDK trials whose
datalog endpoint is the datastore; the SDK then lists, waits for, reads (with filters) and
deletes them. The file store survives a restart, and ``mtasp client datastore`` exports,
imports, lists and deletes with the official command line and file format.
"""

from __future__ import annotations

import asyncio
import collections
import subprocess
from pathlib import Path

import cogment
import grpc
import pytest
from cogment.api import datalog_pb2, datalog_pb2_grpc, trial_datastore_pb2, trial_datastore_pb2_grpc

from mtasp.embedded.trial_datastore.samples import stored_sample
from mtasp.embedded.trial_datastore.server import NO_TRIAL_ID_TO_ADD
from mtasp.embedded.trial_datastore.store import FILE_MAGIC, RecordFile, TrialStore
from mtasp.spec import cog_settings, pb
from tests.embedded.orchestrator.support import (
    _test_loop,
    actor,
    control,
    run_trial,
    start_orchestrator,
    start_sdk_app,
    trial_params,
)
from tests.helpers.services import REPO, VENV_BIN, ServiceProcess, free_port, port_open

CLIENT_TIMEOUT_S = 60
REFUSED_CALLS = 100


class Datastore:
    def __init__(self, log_dir: Path, name: str, *extra: str, port: int | None = None) -> None:
        self.port = port or free_port()
        self.process = ServiceProcess(
            name,
            [str(VENV_BIN / "mtasp"), "services", "trial_datastore", f"--port={self.port}", *extra],
            log_dir,
        )
        self.process.wait_ready(lambda: port_open(self.port))

    @property
    def endpoint(self) -> str:
        return f"grpc://127.0.0.1:{self.port}"

    def client(self, *argv: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [
                str(VENV_BIN / "mtasp"),
                "client",
                "--timeout=30s",
                "datastore",
                f"--endpoint={self.endpoint}",
                *argv,
            ],
            capture_output=True,
            text=True,
            timeout=CLIENT_TIMEOUT_S,
            cwd=REPO,
        )

    def sdk(self, scenario, timeout: float = 60.0):
        """Run ``scenario(datastore)`` with the SDK's Datastore for this endpoint."""

        async def main():
            context = cogment.Context(cog_settings=cog_settings, user_id="tests", prometheus_registry=None)
            datastore = context.get_datastore(cogment.Endpoint(self.endpoint))
            return await asyncio.wait_for(scenario(datastore), timeout)

        return asyncio.run_coroutine_threadsafe(main(), _test_loop()).result(timeout + 5)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    logs = tmp_path_factory.mktemp("datastore-logs")
    datastore = Datastore(logs, "trial_datastore")
    app = start_sdk_app(logs, "sdk_app-datastore")
    orchestrator = start_orchestrator(logs, "orchestrator-datastore")
    yield datastore, app, orchestrator
    orchestrator.process.stop()
    app.process.stop()
    datastore.process.stop()


def _params(app, datastore, steps: int, **properties: str):
    params = trial_params(
        app.endpoint,
        [actor("a", actor_class="teacher", endpoint=app.endpoint), actor("b", endpoint=app.endpoint)],
        env_script={
            "rewards": [{"at": 1, "value": 2.0, "to": ["teacher.*"]}],
            "messages": [{"at": 2, "to": ["b"]}],
        },
        datalog=datastore.endpoint,
        max_steps=steps,
    )
    params.properties.update(properties)
    return params


def _run(orchestrator, app, datastore, trial_id: str, steps: int = 4, **properties: str) -> None:
    """Run a trial logged into ``datastore``, and return once the datastore has its ENDED sample."""
    control(
        orchestrator,
        lambda controller, _: run_trial(controller, _params(app, datastore, steps, **properties), trial_id),
    )
    datastore.sdk(lambda store: _ticks(store, trial_id))  # the samples are followed to the ENDED one


def test_ended_trials_and_their_samples_through_the_sdk(stack):
    datastore, app, orchestrator = stack
    _run(orchestrator, app, datastore, "stored-1", kind="ended")

    async def scenario(store):
        [info] = await store.get_trials(ids=["stored-1"])
        samples = [sample async for sample in store.all_samples([info])]
        only_b = [
            sample
            async for sample in store.all_samples(
                [info], actor_names=["b"], fields=[cogment.DatastoreFields.ACTION]
            )
        ]
        by_property = await store.get_trials(properties={"kind": "ended"})
        return info, samples, only_b, by_property

    info, samples, only_b, by_property = datastore.sdk(scenario)
    assert (info.trial_state, info.sample_count, info.user_id) == (
        cogment.TrialState.ENDED,
        6,
        "log exporter server",
    )
    assert [a.name for a in info.parameters.actors] == ["a", "b"]
    assert [s.tick_id for s in samples] == list(range(6))
    assert samples[
        -1
    ].trial_state == cogment.TrialState.ENDED
    tick1 = samples[1].actors_data
    assert tick1["a"].observation.step == 1
    assert tick1["a"].action.values == b"a:1"
    assert samples[1].actors_data["a"].reward == pytest.approx(2.0)  # the env's reward to teacher.*
    # The environment is sender -1 (the SDK's `sender` then names the last actor: its quirk).
    assert [r.sender for r in samples[1]._raw_sample.actor_samples[0].received_rewards] == [-1]
    assert not samples[1]._raw_sample.actor_samples[1].HasField("reward")  # b is no teacher
    assert [m.sender for m in samples[2]._raw_sample.actor_samples[1].received_messages] == [-1]
    assert all(list(s.actors_data) == ["b"] for s in only_b)  # the actor filter
    assert only_b[1].actors_data["b"].action.values == b"b:1"
    assert only_b[1].actors_data["b"].observation is None  # the field filter
    assert [t.trial_id for t in by_property] == ["stored-1"]


def test_a_live_trial_is_waited_for_and_followed_to_its_end(stack):
    datastore, app, orchestrator = stack

    async def follow(store):
        async for info in store.all_trials(wait_for_trials=30, properties={"kind": "live"}):
            return [sample.tick_id async for sample in store.all_samples([info])]

    following = asyncio.run_coroutine_threadsafe(asyncio.to_thread(datastore.sdk, follow), _test_loop())
    _run(orchestrator, app, datastore, "live-1", steps=30, kind="live")
    assert following.result(60) == list(range(32))  # every sample, the last one ENDED


def test_delete_trials_through_the_sdk_and_the_command_line(stack):
    datastore, app, orchestrator = stack
    for trial_id in ("doomed-1", "doomed-2"):
        _run(orchestrator, app, datastore, trial_id, kind="doomed")

    async def delete_first(store):
        await store.delete_trials(["doomed-1"])
        return [t.trial_id for t in await store.get_trials(properties={"kind": "doomed"})]

    assert datastore.sdk(delete_first) == ["doomed-2"]
    done = datastore.client("delete_trials", "doomed-2")
    assert done.returncode == 0, done.stderr
    assert done.stdout == "1 trials no longer stored\n"
    assert datastore.sdk(lambda store: store.get_trials(properties={"kind": "doomed"})) == []


def test_a_stream_without_a_trial_id_is_refused_with_its_reason_every_time(stack):
    """The refusal waits for the client's first message: sent before it, a grpc.aio client whose
    write is still in flight reads INTERNAL "Internal error from Core" instead (about 1 call in 20
    did, before the fix), so 100 calls in a row all see the reason."""
    datastore = stack[0]

    async def refusals() -> list[tuple[grpc.StatusCode, str]]:
        seen = []
        async with grpc.aio.insecure_channel(f"127.0.0.1:{datastore.port}") as channel:
            samples = trial_datastore_pb2_grpc.TrialDatastoreSPStub(channel)
            datalog = datalog_pb2_grpc.DatalogSPStub(channel)
            for _ in range(REFUSED_CALLS):
                add = samples.AddSample()  # stream -> reply: its answer is the call itself
                seen.append(await _refusal(add, trial_datastore_pb2.AddSampleRequest(), lambda c=add: c))
                log = datalog.RunTrialDatalog()  # stream <-> stream: its answer is the first reply
                seen.append(await _refusal(log, datalog_pb2.RunTrialDatalogInput(), log.read))
        return seen

    seen = asyncio.run_coroutine_threadsafe(refusals(), _test_loop()).result(CLIENT_TIMEOUT_S)
    no_id = grpc.StatusCode.INVALID_ARGUMENT
    assert collections.Counter(seen) == {
        (no_id, NO_TRIAL_ID_TO_ADD): REFUSED_CALLS,
        (no_id, 'DatalogServer.RunTrialDatalog: missing required header "trial-id"'): REFUSED_CALLS,
    }


async def _refusal(call, message, answer) -> tuple[grpc.StatusCode, str]:
    """The status of a stream that sends ``message``, half-closes and awaits ``answer()``: a refusal."""
    try:
        await call.write(message)
        await call.done_writing()
        await answer()
    except grpc.aio.AioRpcError as error:
        return error.code(), error.details()
    raise AssertionError("the call was not refused")


def test_export_import_round_trip_and_list_trials(stack, tmp_path):
    datastore, app, orchestrator = stack
    _run(orchestrator, app, datastore, "exported-1", kind="exported")
    export = tmp_path / "trials.samples"
    done = datastore.client("export", f"--file={export}", "exported-1")
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"1 trials exported to '{export}'")
    assert export.read_bytes().startswith(b"COGMENTTRIALS001")

    other = Datastore(tmp_path, "trial_datastore-import")
    try:
        imported = other.client("import", f"--file={export}", "--prefix=copy-")
        assert imported.returncode == 0, imported.stderr
        assert imported.stdout == f"1 trials imported (6 samples) from '{export}'\n"
        listing = other.client("list_trials")
        assert "copy-exported-1" in listing.stdout
        assert "cogment CLI" in listing.stdout
        assert "1 trials retrieved, next trial handle is <1>" in listing.stdout
        again = other.client("import", f"--file={export}", "--prefix=copy-")
        assert again.returncode == 2
        assert "already exist in target datastore, import aborted" in again.stderr

        async def raw(store, trial_id):
            [info] = await store.get_trials(ids=[trial_id])
            return [s._raw_sample.SerializeToString() async for s in store.all_samples([info])]

        original = datastore.sdk(lambda store: raw(store, "exported-1"))
        copied = other.sdk(lambda store: raw(store, "copy-exported-1"))
        strip = [trial_datastore_pb2.StoredTrialSample.FromString(data) for data in copied]
        for sample in strip:
            sample.trial_id = "exported-1"
        assert [s.SerializeToString() for s in strip] == original
    finally:
        other.process.stop()
    bad = datastore.client("import", f"--file={tmp_path / 'missing'}")
    assert bad.returncode == 2
    assert "No such file" in bad.stderr


def test_the_file_store_survives_a_restart(stack, tmp_path):
    _, app, orchestrator = stack
    path = tmp_path / "store" / "trials.db"
    first = Datastore(tmp_path, "trial_datastore-file-1", f"--file_storage={path}")
    try:
        _run(orchestrator, app, first, "kept-1", kind="kept")
        before = first.sdk(lambda store: _ticks(store, "kept-1"))
    finally:
        first.process.stop()
    restarted = Datastore(tmp_path, "trial_datastore-file-2", f"--file_storage={path}")
    try:
        assert restarted.sdk(lambda store: _ticks(store, "kept-1")) == before == (6, list(range(6)))
    finally:
        restarted.process.stop()


async def _ticks(store, trial_id):
    [info] = await store.get_trials(ids=[trial_id])
    ticks = [sample.tick_id async for sample in store.all_samples([info])]  # to the ENDED sample
    [info] = await store.get_trials(ids=[trial_id])
    return info.sample_count, ticks


def test_a_record_cut_short_by_a_crash_is_dropped(tmp_path):
    path = tmp_path / "trials.db"

    async def write_then_cut():
        store = TrialStore(file=RecordFile(path))
        store.add_trial("t", "u", trial_params("grpc://x:1", [actor("a", endpoint="grpc://x:1")]))
        store.add_samples([trial_datastore_pb2.StoredTrialSample(trial_id="t", tick_id=0)])
        store.close()

    asyncio.run(write_then_cut())
    whole = path.read_bytes()
    path.write_bytes(whole[:-3])  # the last sample, half written
    store = TrialStore(file=RecordFile(path))
    assert store.trials["t"].samples_count == 0
    assert path.read_bytes().startswith(FILE_MAGIC)
    assert len(path.read_bytes()) < len(whole) - 3
    store.close()


def test_rewards_and_messages_are_spread_as_the_official_datalog_server_does():
    params = trial_params(
        "grpc://x:1",
        [
            actor("t0", actor_class="teacher", endpoint="grpc://x:1"),
            actor("t1", actor_class="teacher", endpoint="grpc://x:1"),
            actor("s", endpoint="grpc://x:1"),
        ],
    )
    sample = datalog_pb2.DatalogSample()
    reward = sample.rewards.add(receiver_name="teacher.*")
    reward.sources.add(sender_name="env", value=1.0, confidence=1.0)
    reward.sources.add(sender_name="s", value=4.0, confidence=3.0)
    sample.messages.add(sender_name="t0", receiver_name="s").payload.Pack(pb.Action(values=b"hi"))
    stored = stored_sample("trial", sample, params)
    teachers = stored.actor_samples[:2]
    assert [t.reward for t in teachers] == [pytest.approx(3.25)] * 2  # (1*1 + 4*3) / (1+3)
    assert [[r.sender for r in t.received_rewards] for t in teachers] == [[-1, 2], [-1, 2]]
    assert [r.receiver for r in stored.actor_samples[2].sent_rewards] == [0, 1]
    assert not stored.actor_samples[2].HasField("reward")
    assert [m.receiver for m in stored.actor_samples[0].sent_messages] == [2]
    assert [m.sender for m in stored.actor_samples[2].received_messages] == [0]


def test_a_file_that_is_not_a_datastore_file_is_refused_naming_it(tmp_path):
    other = tmp_path / "notes.txt"
    other.write_text("not trials")
    argv = [str(VENV_BIN / "mtasp"), "services", "trial_datastore", f"--port={free_port()}",
            f"--file_storage={other}"]
    process = ServiceProcess("trial_datastore-bad-file", argv, tmp_path)
    assert process.wait_exit(30) == 2
    assert f"--file_storage: {other} is not a trial datastore file (bad header)" in process.log_text()
    assert other.read_text() == "not trials"  # left as it was
