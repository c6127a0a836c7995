"""One orchestrator and one SDK app process, shared by the orchestrator tests."""

from __future__ import annotations

import pytest

from tests.embedded.orchestrator.support import start_orchestrator, start_sdk_app


@pytest.fixture(scope="session")
def logs(tmp_path_factory):
    return tmp_path_factory.mktemp("orchestrator-logs")


@pytest.fixture(scope="session")
def orchestrator(logs):
    orchestrator = start_orchestrator(logs)
    yield orchestrator
    orchestrator.process.stop()


@pytest.fixture(scope="session")
def app(logs):
    app = start_sdk_app(logs)
    yield app
    app.process.stop()
