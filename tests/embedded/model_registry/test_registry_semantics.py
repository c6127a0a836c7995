"""The official registry's rules (``--mtasp_extensions`` empty, the default of the command).

Our differences, on in the embedded stack, are tested where the features are
(test_registry_lifecycle.py: numbers never reused, each model's latest pinned); here their
official side: numbers of lost published versions come back, and the latest can be evicted.
"""

from __future__ import annotations

import signal
from collections.abc import Callable
from pathlib import Path

from tests.embedded.model_registry.registry_helpers import RegistryProcess, run_async, sdk_registry

Factory = Callable[..., RegistryProcess]


def test_official_numbers_follow_the_latest_version_left(registry_factory: Factory, tmp_path: Path) -> None:
    archive = tmp_path / "archive"
    first = registry_factory(archive_dir=archive, extensions="")

    async def publish() -> list[int]:
        registry = await sdk_registry(first.endpoint)
        stored = await registry.store_model("m", b"stored-1")
        published = [await registry.publish_model("m", f"p{step}".encode()) for step in (2, 3)]
        return [stored.iteration, *(info.iteration for info in published)]
    assert run_async(publish()) == [1, 2, 3]
    assert first.stop(signal.SIGTERM) == 0
    second = registry_factory(archive_dir=archive, extensions="")

    async def after_restart() -> int:
        registry = await sdk_registry(second.endpoint)
        return (await registry.publish_model("m", b"again")).iteration
    assert run_async(after_restart()) == 2  # 2 and 3 were published only: lost, and handed out again


def test_official_cache_can_evict_a_models_latest(registry_factory: Factory) -> None:
    process = registry_factory("--cache_max_items", "2", extensions="")

    async def scenario() -> tuple[bytes | None, bytes | None]:
        registry = await sdk_registry(process.endpoint)
        await registry.publish_model("a", b"a1")
        for step in range(1, 4):
            await registry.publish_model("b", f"b{step}".encode())
        return await registry.retrieve_model("a", -1), await registry.retrieve_model("b", -1)
    assert run_async(scenario()) == (None, b"b3")  # a's latest went, unpinned: plain LRU
