"""Fixtures that run the model registry as a real process (helpers: registry_helpers.py)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.embedded.model_registry.registry_helpers import RegistryProcess, start_registry


@pytest.fixture
def registry_factory(tmp_path: Path) -> Iterator[Callable[..., RegistryProcess]]:
    """Start registries on demand (archive under tmp_path by default); kill leftovers after the test."""
    started: list[RegistryProcess] = []

    def factory(*args: str, archive_dir: Path | None = None, **kwargs: Any) -> RegistryProcess:
        registry = start_registry(archive_dir or tmp_path / "archive", *args, **kwargs)
        started.append(registry)
        return registry

    yield factory
    for registry in started:
        registry.release()


@pytest.fixture(scope="module")
def shared_registry(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RegistryProcess]:
    """One registry for a whole test module; tests use distinct model ids."""
    registry = start_registry(tmp_path_factory.mktemp("shared") / "archive")
    yield registry
    try:
        code = registry.stop()
        assert code == 0, f"the model registry exited with {code}:\n{registry.log}"
        assert "Traceback" not in registry.log, registry.log
    finally:
        registry.release()
