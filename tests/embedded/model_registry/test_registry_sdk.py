"""The model registry process driven by the real Cogment SDK client (and a raw stub where the
SDK hides the status codes). One registry process serves the whole module; each test uses its
own model ids."""

from __future__ import annotations

import asyncio
import base64
import hashlib
import os

import cogment
import cogment.api.common_pb2 as common_api
import cogment.api.model_registry_pb2 as registry_api
import grpc
import pytest

from tests.embedded.model_registry.registry_helpers import RegistryProcess, raw_stub, run_async, sdk_registry

WATCH_TIMEOUT_S = 20.0


def sha256_b64(data: bytes) -> str:
    return base64.b64encode(hashlib.sha256(data).digest()).decode("ascii")


async def expect_status(call, code: grpc.StatusCode) -> str:
    """Await ``call`` and return its error details, failing unless it ends with ``code``."""
    with pytest.raises(grpc.aio.AioRpcError) as raised:
        await call
    assert raised.value.code() == code, raised.value.details()
    return raised.value.details()


def version_chunks(model_id: str, data: bytes, size: int | None = None, data_hash: str = "",
                   archived: bool = False, chunk_size: int = 1 << 20) -> list:
    header = registry_api.CreateVersionRequestChunk.Header(version_info=registry_api.ModelVersionInfo(
        model_id=model_id, archived=archived, data_size=len(data) if size is None else size,
        data_hash=data_hash))
    chunks = [registry_api.CreateVersionRequestChunk(header=header)]
    for offset in range(0, len(data), chunk_size):
        body = registry_api.CreateVersionRequestChunk.Body(data_chunk=data[offset: offset + chunk_size])
        chunks.append(registry_api.CreateVersionRequestChunk(body=body))
    return chunks


async def create_model(stub, model_id: str) -> None:
    await stub.CreateOrUpdateModel(registry_api.CreateOrUpdateModelRequest(
        model_info=registry_api.ModelInfo(model_id=model_id)))


def test_store_publish_list_and_retrieve(shared_registry: RegistryProcess) -> None:
    async def scenario() -> None:
        registry = await sdk_registry(shared_registry.endpoint)
        stored = await registry.store_model("policy", b"weights-1", {"step": "100"})
        published = await registry.publish_model("policy", b"weights-22")
        assert (stored.iteration, stored.stored, stored.size) == (1, True, 9)
        assert stored.hash == sha256_b64(b"weights-1")
        assert dict(stored.properties) == {"step": "100"}
        assert (published.iteration, published.stored) == (2, False)
        assert stored.timestamp > 0
        assert published.timestamp >= stored.timestamp

        assert await registry.retrieve_model("policy", 1) == b"weights-1"
        assert await registry.retrieve_model("policy", 2) == b"weights-22"
        assert await registry.retrieve_model("policy", -1) == b"weights-22"
        assert await registry.retrieve_model("policy", -2) == b"weights-1"
        assert (await registry.get_iteration_info("policy", -1)).iteration == 2
        iterations = await registry.list_iterations("policy")
        assert [(i.iteration, i.stored, i.size) for i in iterations] == [(1, True, 9), (2, False, 10)]
        assert "policy" in [model.name for model in await registry.list_models()]

    run_async(scenario())


def test_missing_versions_are_not_found(shared_registry: RegistryProcess) -> None:
    async def scenario() -> None:
        registry = await sdk_registry(shared_registry.endpoint)
        await registry.publish_model("sparse", b"only-one")
        # The SDK turns NOT_FOUND for a version of a known model into None...
        assert await registry.retrieve_model("sparse", 7) is None
        assert await registry.retrieve_model("sparse", -2) is None
        assert await registry.get_iteration_info("sparse", 7) is None
        # ... and for an unknown model into an error.
        with pytest.raises(cogment.CogmentError, match="Unknown model"):
            await registry.retrieve_model("never-created", -1)

        async with grpc.aio.insecure_channel(shared_registry.address) as channel:
            stub = raw_stub(channel)
            for number in (0, 2, -2):
                request = registry_api.RetrieveVersionDataRequest(model_id="sparse", version_number=number)
                call = stub.RetrieveVersionData(request)
                details = await expect_status(call.read(), grpc.StatusCode.NOT_FOUND)
                assert "sparse" in details
            await expect_status(stub.RetrieveVersionInfos(registry_api.RetrieveVersionInfosRequest(
                model_id="sparse", version_numbers=[1, 5])), grpc.StatusCode.NOT_FOUND)
            await expect_status(stub.RetrieveVersionInfos(registry_api.RetrieveVersionInfosRequest(
                model_id="never-created")), grpc.StatusCode.NOT_FOUND)
            await expect_status(stub.RetrieveModels(registry_api.RetrieveModelsRequest(
                model_ids=["sparse", "never-created"])), grpc.StatusCode.NOT_FOUND)
            await create_model(stub, "no-version-yet")
            details = await expect_status(stub.RetrieveVersionData(registry_api.RetrieveVersionDataRequest(
                model_id="no-version-yet", version_number=-1)).read(), grpc.StatusCode.NOT_FOUND)
            assert "no version yet" in details

    run_async(scenario())


def test_paging_of_models_and_versions(shared_registry: RegistryProcess) -> None:
    async def scenario() -> None:
        registry = await sdk_registry(shared_registry.endpoint)
        names = [f"paged-{index:02d}" for index in range(23)]
        for name in names:
            await registry.update_model_info(name, {"index": name[-2:]})
        for step in range(20):  # a multiple of the SDK's page of 10: its "one extra request" case
            await registry.publish_model("paged-00", f"v{step}".encode())

        models = await registry.list_models()
        listed = [model.name for model in models]
        assert len(listed) == len(set(listed)), "a model was listed twice across pages"
        assert set(names) <= set(listed)
        assert [i.iteration for i in await registry.list_iterations("paged-00")] == list(range(1, 21))

        async with grpc.aio.insecure_channel(shared_registry.address) as channel:
            stub = raw_stub(channel)
            page = await stub.RetrieveVersionInfos(registry_api.RetrieveVersionInfosRequest(
                model_id="paged-00", versions_count=5, version_handle="8"))
            assert [v.version_number for v in page.version_infos] == [8, 9, 10, 11, 12]
            assert page.next_version_handle == "13"
            picked = await stub.RetrieveVersionInfos(registry_api.RetrieveVersionInfosRequest(
                model_id="paged-00", version_numbers=[3, -1, -20]))
            assert [v.version_number for v in picked.version_infos] == [3, 20, 1]
            await expect_status(stub.RetrieveModels(registry_api.RetrieveModelsRequest(model_handle="x")),
                                grpc.StatusCode.INVALID_ARGUMENT)

    run_async(scenario())


def test_model_properties_are_replaced(shared_registry: RegistryProcess) -> None:
    async def scenario() -> None:
        registry = await sdk_registry(shared_registry.endpoint)
        await registry.update_model_info("props", {"a": "1", "b": "2"})
        await registry.update_model_info("props", {"c": "3"})
        assert dict((await registry.get_model_info("props")).properties) == {"c": "3"}

    run_async(scenario())


def upper(data: bytes) -> bytes:
    return data.upper()


def test_track_latest_model_follows_new_versions(shared_registry: RegistryProcess) -> None:
    async def scenario() -> None:
        registry = await sdk_registry(shared_registry.endpoint)
        await registry.publish_model("tracked", b"first")
        latest = await registry.track_latest_model("tracked", deserialize_func=upper)
        # SDK 2.10.1 bug: LatestModel.is_deserialized() reads `deserialized_func` (sic) and
        # raises AttributeError; we check the deserialised value instead.
        model, info = await asyncio.wait_for(latest.get(), WATCH_TIMEOUT_S)
        assert (model, info.iteration) == (b"FIRST", 1)

        waiter = asyncio.create_task(latest.wait_for_newer(1))
        await registry.store_model("tracked", b"second")
        await asyncio.wait_for(waiter, WATCH_TIMEOUT_S)
        model, info = latest.get_no_wait()
        assert (model, info.iteration, info.stored) == (b"SECOND", 2, True)

    run_async(scenario())


def test_track_latest_model_waits_for_the_model_to_exist(shared_registry: RegistryProcess) -> None:
    async def scenario() -> None:
        registry = await sdk_registry(shared_registry.endpoint)
        tracking = asyncio.create_task(registry.track_latest_model("late-comer", initial_wait=30))
        await registry.publish_model("late-comer", b"hello")
        latest = await asyncio.wait_for(tracking, WATCH_TIMEOUT_S)
        model, info = await asyncio.wait_for(latest.get(), WATCH_TIMEOUT_S)
        assert (model, info.iteration) == (b"hello", 1)

    run_async(scenario())


def test_version_update_stream(shared_registry: RegistryProcess) -> None:
    async def scenario() -> None:
        async with grpc.aio.insecure_channel(shared_registry.address) as channel:
            stub = raw_stub(channel)
            unknown = stub.VersionUpdate(registry_api.VersionUpdateRequest(model_id="nobody"))
            await expect_status(unknown.read(), grpc.StatusCode.INVALID_ARGUMENT)

            await create_model(stub, "watched")
            await stub.CreateVersion(iter(version_chunks("watched", b"one")))
            updates = stub.VersionUpdate(registry_api.VersionUpdateRequest(model_id="watched"))
            first = await asyncio.wait_for(updates.read(), WATCH_TIMEOUT_S)
            assert first.version_info.version_number == 1  # the current latest, at once
            await stub.CreateVersion(iter(version_chunks("watched", b"two", archived=True)))
            second = await asyncio.wait_for(updates.read(), WATCH_TIMEOUT_S)
            assert (second.version_info.version_number, second.version_info.archived) == (2, True)

            await stub.DeleteModel(registry_api.DeleteModelRequest(model_id="watched"))
            await expect_status(asyncio.wait_for(updates.read(), WATCH_TIMEOUT_S), grpc.StatusCode.NOT_FOUND)

    run_async(scenario())


def test_delete_model(shared_registry: RegistryProcess) -> None:
    async def scenario() -> None:
        registry = await sdk_registry(shared_registry.endpoint)
        await registry.store_model("doomed", b"bytes")
        await registry.publish_model("doomed", b"more bytes")
        assert (shared_registry.archive_dir / "doomed").is_dir()
        await registry.remove_model("doomed")
        assert "doomed" not in [model.name for model in await registry.list_models()]
        assert not (shared_registry.archive_dir / "doomed").exists()
        with pytest.raises(cogment.CogmentError, match="Unknown model"):
            await registry.retrieve_model("doomed", 1)
        async with grpc.aio.insecure_channel(shared_registry.address) as channel:
            await expect_status(raw_stub(channel).DeleteModel(registry_api.DeleteModelRequest(
                model_id="doomed")), grpc.StatusCode.NOT_FOUND)
        # A model re-created under the same id starts afresh.
        assert (await registry.publish_model("doomed", b"reborn")).iteration == 1

    run_async(scenario())


BAD_MODEL_IDS = ["", "..", ".", "../escape", "/etc/passwd", "a/b", "a\\b", "with space", ".hidden",
                 "-dash-first", "tab\there", "new\nline", "caf\u00e9", "x" * 129]


@pytest.mark.parametrize("model_id", BAD_MODEL_IDS)
def test_bad_model_ids_are_refused(shared_registry: RegistryProcess, model_id: str) -> None:
    async def scenario() -> None:
        async with grpc.aio.insecure_channel(shared_registry.address) as channel:
            stub = raw_stub(channel)
            details = await expect_status(stub.CreateOrUpdateModel(registry_api.CreateOrUpdateModelRequest(
                model_info=registry_api.ModelInfo(model_id=model_id))), grpc.StatusCode.INVALID_ARGUMENT)
            assert "model id" in details
            await expect_status(stub.CreateVersion(iter(version_chunks(model_id, b"data"))),
                                grpc.StatusCode.INVALID_ARGUMENT)
            await expect_status(stub.RetrieveVersionData(registry_api.RetrieveVersionDataRequest(
                model_id=model_id, version_number=-1)).read(), grpc.StatusCode.INVALID_ARGUMENT)
            await expect_status(stub.DeleteModel(registry_api.DeleteModelRequest(model_id=model_id)),
                                grpc.StatusCode.INVALID_ARGUMENT)

    before = set(shared_registry.archive_dir.parent.rglob("*"))
    run_async(scenario())
    assert set(shared_registry.archive_dir.parent.rglob("*")) == before


def test_size_and_hash_mismatches_are_refused(shared_registry: RegistryProcess) -> None:
    data = os.urandom(3000)

    async def scenario() -> None:
        async with grpc.aio.insecure_channel(shared_registry.address) as channel:
            stub = raw_stub(channel)
            await create_model(stub, "checked")
            refused = {
                "short": version_chunks("checked", data, size=len(data) + 1, chunk_size=1000),
                "long": version_chunks("checked", data, size=len(data) - 1, chunk_size=1000),
                "hash": version_chunks("checked", data, data_hash=sha256_b64(data[:-1]), chunk_size=1000),
                "no header": version_chunks("checked", data)[1:],
                "two headers": version_chunks("checked", data) * 2,
                "empty": [],
            }
            for name, chunks in refused.items():
                details = await expect_status(stub.CreateVersion(iter(chunks)),
                                              grpc.StatusCode.INVALID_ARGUMENT)
                assert details, name
            await expect_status(stub.CreateVersion(iter(version_chunks("unknown-model", data))),
                                grpc.StatusCode.NOT_FOUND)

            good = version_chunks("checked", data, data_hash=sha256_b64(data))
            reply = await stub.CreateVersion(iter(good))
            assert (reply.version_info.version_number, reply.version_info.data_hash) == (1, sha256_b64(data))
            request = registry_api.RetrieveVersionInfosRequest(model_id="checked")
            infos = await stub.RetrieveVersionInfos(request)
            assert [v.version_number for v in infos.version_infos] == [1]

    run_async(scenario())


def test_empty_data_is_one_empty_chunk(shared_registry: RegistryProcess) -> None:
    async def scenario() -> None:
        async with grpc.aio.insecure_channel(shared_registry.address) as channel:
            stub = raw_stub(channel)
            await create_model(stub, "empty")
            await stub.CreateVersion(iter(version_chunks("empty", b"", archived=True)))
            chunks = [chunk async for chunk in stub.RetrieveVersionData(
                registry_api.RetrieveVersionDataRequest(model_id="empty", version_number=-1))]
            assert [chunk.data_chunk for chunk in chunks] == [b""]

    run_async(scenario())


def test_fifty_megabyte_model_round_trip(shared_registry: RegistryProcess) -> None:
    data = os.urandom(50 * 1000 * 1000)

    async def scenario() -> None:
        registry = await sdk_registry(shared_registry.endpoint)
        info = await registry.store_model("big", data)
        assert (info.size, info.hash) == (len(data), sha256_b64(data))
        assert await registry.retrieve_model("big", info.iteration) == data

    run_async(scenario())
    assert (shared_registry.archive_dir / "big" / "v000000001.data").read_bytes() == data


def test_status_and_version(shared_registry: RegistryProcess) -> None:
    async def scenario() -> None:
        async with grpc.aio.insecure_channel(shared_registry.address) as channel:
            stub = raw_stub(channel)
            status = await stub.Status(common_api.StatusRequest(names=["overall_load"]))
            assert dict(status.statuses) == {"overall_load": "0"}
            version = await stub.Version(common_api.VersionRequest())
            assert version.versions[0].version

    run_async(scenario())
