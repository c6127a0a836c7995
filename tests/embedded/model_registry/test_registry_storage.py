"""Unit tests of the registry's storage: model id validation, the archive on disk, the LRU cache,
and the in-process registry rules that need a damaged or half-written archive to observe."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mtasp.embedded.model_registry.registry import (
    DamagedArchiveError,
    InvalidRequestError,
    ModelRegistry,
    UnknownVersionError,
)
from mtasp.embedded.model_registry.storage import (
    Archive,
    ArchiveError,
    ModelInfo,
    VersionCache,
    atomic_write,
    compute_data_hash,
)
from mtasp.embedded.model_registry.validation import InvalidModelIdError, validate_model_id
from tests.embedded.model_registry.registry_helpers import run_async


@pytest.mark.parametrize("model_id", ["a", "Policy_2", "teacher-0.v3", "9lives", "x" * 128])
def test_valid_model_ids(model_id: str) -> None:
    assert validate_model_id(model_id) == model_id


@pytest.mark.parametrize(("model_id", "reason"), [
    ("", "empty"), ("..", "not allowed"), ("a/../b", "not allowed"), ("/abs", "not allowed"),
    (".git", "not allowed"), ("x" * 129, "129 characters"), ("a\x00b", "not allowed"),
])
def test_invalid_model_ids(model_id: str, reason: str) -> None:
    with pytest.raises(InvalidModelIdError, match=reason):
        validate_model_id(model_id)


def test_atomic_write_replaces_the_whole_file(tmp_path: Path) -> None:
    target = tmp_path / "file.bin"
    atomic_write(target, b"old content")
    atomic_write(target, b"new", durable=False)
    assert target.read_bytes() == b"new"
    assert [path.name for path in tmp_path.iterdir()] == ["file.bin"]


async def _registry_with_versions(root: Path) -> ModelRegistry:
    registry = ModelRegistry(Archive(root), cache_max_items=1)
    await registry.open()
    await registry.create_or_update_model(ModelInfo("m", {"k": "v"}))
    for data in (b"one", b"two", b"three"):
        await registry.create_version("m", data, compute_data_hash(data), archived=True)
    return registry


def test_load_sweeps_crash_leftovers(tmp_path: Path) -> None:
    root = tmp_path / "archive"
    run_async(_registry_with_versions(root))
    model_dir = root / "m"
    (model_dir / ".v000000004.data.1234abcd.tmp").write_bytes(b"half a write")
    (model_dir / "v000000004.data").write_bytes(b"data whose info was never written")
    (model_dir / "v000000002.data").unlink()  # a version whose data vanished is skipped
    (root / ".trash-old-1234abcd").mkdir()
    (root / "half-created").mkdir()  # no model.json: nothing was ever stored there

    loaded = Archive(root).load()

    assert [model.info for model in loaded] == [ModelInfo("m", {"k": "v"})]
    assert [v.version_number for v in loaded[0].versions] == [1, 3]
    assert loaded[0].last_version_number == 3
    assert sorted(path.name for path in model_dir.iterdir()) == [
        "model.json", "v000000001.data", "v000000001.json", "v000000002.json", "v000000003.data",
        "v000000003.json"]
    assert not (root / ".trash-old-1234abcd").exists()


def test_unreadable_metadata_is_an_archive_error_naming_the_file(tmp_path: Path) -> None:
    root = tmp_path / "archive"
    run_async(_registry_with_versions(root))
    (root / "m" / "model.json").write_text("{not json")
    with pytest.raises(ArchiveError, match=r"model\.json"):
        Archive(root).load()
    (root / "m" / "model.json").write_text(json.dumps({"format": 99, "model_id": "m"}))
    with pytest.raises(ArchiveError, match="format 1"):
        Archive(root).load()


def test_damaged_archived_data_is_refused(tmp_path: Path) -> None:
    root = tmp_path / "archive"

    async def scenario() -> None:
        registry = await _registry_with_versions(root)
        data_path = root / "m" / "v000000001.data"
        data_path.write_bytes(b"ONE")  # same size, different bytes; v1 is no longer cached
        with pytest.raises(DamagedArchiveError, match=r"v000000001\.data"):
            await registry.version_data("m", 1)
        assert await registry.version_data("m", 2) == b"two"

    run_async(scenario())


def test_version_number_resolution(tmp_path: Path) -> None:
    async def scenario() -> None:
        registry = await _registry_with_versions(tmp_path / "archive")
        assert [registry.version_info("m", n).version_number for n in (1, 3, -1, -2, -3)] == [1, 3, 3, 2, 1]
        for number in (0, 4, -4):
            with pytest.raises(UnknownVersionError):
                registry.version_info("m", number)
        with pytest.raises(InvalidRequestError, match="model id"):
            registry.version_info("../m", 1)
        assert [v.version_number for v in registry.list_versions("m", first=2, count=1)] == [2]

    run_async(scenario())


def test_cache_evicts_least_recently_used_unpinned_entries() -> None:
    evicted: list[tuple[str, int]] = []
    cache = VersionCache(2, on_evict=evicted.append)
    cache.put(("m", 1), b"1")
    cache.put(("m", 2), b"2", pinned=True)
    assert cache.get(("m", 1)) == b"1"  # now more recently used than 2, but 2 is pinned anyway
    cache.put(("m", 3), b"3")
    assert evicted == [("m", 1)]
    cache.put(("m", 4), b"4", pinned=True)
    assert evicted == [("m", 1), ("m", 3)]
    cache.put(("m", 5), b"5", pinned=True)
    assert list(cache.keys()) == [("m", 2), ("m", 4), ("m", 5)]  # over the bound, but all pinned
    cache.unpin(("m", 2))
    assert evicted[-1] == ("m", 2)
    assert list(cache.keys()) == [("m", 4), ("m", 5)]
    cache.remove_model("m")
    assert len(cache) == 0
    assert len(evicted) == 3
    with pytest.raises(ValueError, match="at least 1"):
        VersionCache(0)


def test_cache_is_bounded_by_bytes_too_except_for_pinned_entries():
    evicted: list = []
    cache = VersionCache(100, on_evict=evicted.append, max_bytes=250)
    for i in range(5):
        cache.put(("m", i), b"x" * 100)
    assert sorted(cache.keys()) == [("m", 3), ("m", 4)]
    assert cache.bytes == 200
    assert evicted == [("m", 0), ("m", 1), ("m", 2)]
    cache.put(("p", 1), b"y" * 400, pinned=True)  # pinned: kept over the bound, the others go
    assert list(cache.keys()) == [("p", 1)]
    assert cache.bytes == 400
    cache.put(("p", 1), b"y" * 10, pinned=True)  # a refresh counts its new size only
    assert cache.bytes == 10
    cache.remove(("p", 1))
    assert cache.bytes == 0
    assert len(cache) == 0


def test_retention_keeps_the_last_k_and_every_nth_and_by_default_everything():
    from mtasp.embedded.model_registry.registry import Retention

    assert Retention().dropped(list(range(1, 50))) == []
    assert Retention(2, 5).dropped(list(range(1, 13))) == [1, 2, 3, 4, 6, 7, 8, 9]
    assert Retention(3).dropped([4, 1, 3, 2]) == [1]
