"""The model registry process across restarts, crashes, cache pressure and bad command lines."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
from collections.abc import Callable
from pathlib import Path

import cogment.api.model_registry_pb2 as registry_api
import grpc
import pytest

from tests.embedded.model_registry.registry_helpers import (
    REGISTRY_COMMAND,
    STOP_TIMEOUT_S,
    RegistryProcess,
    raw_stub,
    run_async,
    sdk_registry,
)

Factory = Callable[..., RegistryProcess]


def test_restart_keeps_archived_versions_only(registry_factory: Factory, tmp_path: Path) -> None:
    archive = tmp_path / "archive"
    # The first run takes its settings from the official environment variables.
    first = registry_factory(use_archive_flag=False, env={"COGMENT_MODEL_REGISTRY_ARCHIVE_DIR": str(archive)})

    async def fill() -> None:
        registry = await sdk_registry(first.endpoint)
        await registry.update_model_info("agent", {"role": "teacher"})
        await registry.store_model("agent", b"stored-1", {"note": "kept"})
        await registry.publish_model("agent", b"published-2")
        await registry.store_model("agent", b"stored-3")
        await registry.publish_model("agent", b"published-4")
        await registry.publish_model("ephemeral", b"gone")

    run_async(fill())
    assert first.stop() == 0
    assert (archive / "agent" / "model.json").is_file()

    second = registry_factory(archive_dir=archive)

    async def check_then_crash() -> None:
        registry = await sdk_registry(second.endpoint)
        models = {model.name: dict(model.properties) for model in await registry.list_models()}
        assert models == {"agent": {"role": "teacher"}, "ephemeral": {}}
        iterations = await registry.list_iterations("agent")
        assert [(i.iteration, i.stored) for i in iterations] == [(1, True), (3, True)]
        assert dict(iterations[0].properties) == {"note": "kept"}
        assert await registry.retrieve_model("agent", 1) == b"stored-1"
        assert await registry.retrieve_model("agent", -1) == b"stored-3"
        assert await registry.retrieve_model("agent", 2) is None
        assert await registry.list_iterations("ephemeral") == []
        # Numbers are never reused, even those of published versions lost in the restart.
        assert (await registry.store_model("agent", b"stored-5")).iteration == 5
        assert (await registry.publish_model("ephemeral", b"again")).iteration == 2

    run_async(check_then_crash())
    assert second.stop(signal.SIGKILL) == -signal.SIGKILL

    third = registry_factory(archive_dir=archive)

    async def check_after_crash() -> None:
        registry = await sdk_registry(third.endpoint)
        assert [i.iteration for i in await registry.list_iterations("agent")] == [1, 3, 5]
        assert await registry.retrieve_model("agent", -1) == b"stored-5"
        assert (await registry.publish_model("ephemeral", b"third")).iteration == 3

    run_async(check_after_crash())
    assert third.stop(signal.SIGINT) == 0
    leftovers = [path.name for path in archive.rglob(".*")]
    assert leftovers == [], f"temporary files left in the archive: {leftovers}"


def test_cache_eviction_spares_each_models_latest(registry_factory: Factory) -> None:
    registry_process = registry_factory("--cache_max_items", "2", "--sent_version_chunk_size", "1000")

    async def scenario() -> None:
        registry = await sdk_registry(registry_process.endpoint)
        for step in range(1, 5):
            await registry.publish_model("a", f"a{step}".encode())
        assert [i.iteration for i in await registry.list_iterations("a")] == [3, 4]
        assert await registry.retrieve_model("a", 2) is None
        assert await registry.retrieve_model("a", 3) == b"a3"

        for step in range(1, 4):  # the cache is now full of other entries...
            await registry.publish_model("b", f"b{step}".encode())
        # ... but a's latest stays retrievable, as VersionUpdate announced it.
        assert await registry.retrieve_model("a", -1) == b"a4"
        assert await registry.retrieve_model("b", -1) == b"b3"
        assert await registry.retrieve_model("a", 3) is None

        data = bytes(range(250)) * 10
        await registry.store_model("chunked", data)
        async with grpc.aio.insecure_channel(registry_process.address) as channel:
            sizes = [len(chunk.data_chunk) async for chunk in raw_stub(channel).RetrieveVersionData(
                registry_api.RetrieveVersionDataRequest(model_id="chunked", version_number=-1))]
        assert sizes == [1000, 1000, 500]
        # Archived versions fall out of the cache too, and come back from disk.
        for _ in range(3):
            await registry.publish_model("b", b"pressure")
        assert await registry.retrieve_model("chunked", 1) == data

    run_async(scenario())
    assert registry_process.stop() == 0


def test_stop_ends_open_version_update_streams(registry_factory: Factory) -> None:
    registry_process = registry_factory()

    async def scenario() -> int:
        registry = await sdk_registry(registry_process.endpoint)
        await registry.publish_model("followed", b"v1")
        async with grpc.aio.insecure_channel(registry_process.address) as channel:
            updates = raw_stub(channel).VersionUpdate(registry_api.VersionUpdateRequest(model_id="followed"))
            assert (await updates.read()).version_info.version_number == 1
            code = await asyncio.to_thread(registry_process.stop)
            # UNAVAILABLE is what the SDK's iteration_updates treats as "registry gone", quietly.
            with pytest.raises(grpc.aio.AioRpcError) as raised:  # the stream must not go on
                await updates.read()
            assert raised.value.code() == grpc.StatusCode.UNAVAILABLE, raised.value
        return code

    assert run_async(scenario()) == 0
    assert "Traceback" not in registry_process.log, registry_process.log


def run_cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*REGISTRY_COMMAND, *args], capture_output=True, text=True,
                          timeout=STOP_TIMEOUT_S, env={**os.environ, **(env or {})})


def test_bad_command_lines_exit_with_a_clear_error(tmp_path: Path) -> None:
    not_a_folder = tmp_path / "file"
    not_a_folder.write_text("")
    cases = [
        (["--archive_dir", str(not_a_folder), "--port", "0"], {}, "not a folder"),
        (["--sent_version_chunk_size", "0", "--archive_dir", str(tmp_path)], {}, "--sent_version_chunk_size"),
        (["--cache_max_items", "0", "--archive_dir", str(tmp_path)], {}, "--cache_max_items"),
        (["--archive_dir", str(tmp_path)], {"COGMENT_MODEL_REGISTRY_PORT": "nine"},
         "COGMENT_MODEL_REGISTRY_PORT"),
    ]
    for args, env, expected in cases:
        result = run_cli(*args, env=env)
        assert result.returncode == 2, (args, result.stderr)
        assert expected in result.stderr, (args, result.stderr)
        assert "Traceback" not in result.stderr


def test_a_taken_port_is_a_clear_error(registry_factory: Factory, tmp_path: Path) -> None:
    running = registry_factory()
    result = run_cli("--port", str(running.port), "--archive_dir", str(tmp_path / "other"))
    assert result.returncode == 2, result.stderr
    assert f"127.0.0.1:{running.port}" in result.stderr
    assert "Traceback" not in result.stderr
