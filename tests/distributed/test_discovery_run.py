"""A full ``mtasp train`` whose services find each other through a Cogment directory.

With ``services.discover``, ``mtasp train`` starts ``mtasp services directory`` first; the
orchestrator and the model registry register with ``--directory_endpoint``, the SDK services
(environment, actors, trainer) through ``COGMENT_DIRECTORY_ENDPOINT``, and the launcher, the
orchestrator, the actors and the trainer name every endpoint ``cogment://discover``.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mtasp.config.base import ConfigError, from_dict
from mtasp.config.run import RunConfig
from mtasp.stack.processes import Stack
from tests.distributed.test_end_to_end import EPISODES, QUICK, mtasp, rows

pytest.importorskip("gymnasium_robotics")


@pytest.mark.slow
def test_a_run_with_every_endpoint_discovered_through_the_directory(tmp_path: Path):
    run_dir = tmp_path / "run"
    result = mtasp("train", *QUICK, "--set", "services.discover=true", "--run-dir", str(run_dir),
                   "--no-progress")
    logs = "\n".join(f"--- {log.name}\n{log.read_text()[-3000:]}"
                     for log in sorted((run_dir / "logs").glob("*.log")))
    assert result.returncode == 0, f"{result.stderr}\n{logs}"
    services = json.loads((run_dir / "services.json").read_text())
    assert services["directory"]["url"].startswith("grpc://127.0.0.1:")
    assert [int(r["episode"]) for r in rows(run_dir / "metrics.csv")] == list(range(1, EPISODES + 1))
    assert "directory registration failed" not in logs


def test_the_launcher_is_told_cogment_discover_for_the_services_started_here(tmp_path: Path):
    config = from_dict(RunConfig, {"services": {"discover": True, "directory": "grpc://127.0.0.1:9005",
                                                "environment": "grpc://127.0.0.1:7000"}})
    stack = Stack(config, tmp_path, "run-1")
    stack.urls.update(orchestrator="grpc://127.0.0.1:1", model_registry="grpc://127.0.0.1:2",
                      actors="grpc://127.0.0.1:3", datalog="grpc://127.0.0.1:4")
    assert stack.launcher_endpoints() == {
        "model_registry": "cogment://discover", "orchestrator": "cogment://discover",
        "environment": "grpc://127.0.0.1:7000",  # given explicitly: stays explicit
        "actors": "cogment://discover", "datalog": "cogment://discover"}
    assert stack.launcher_env()["COGMENT_DIRECTORY_ENDPOINT"] == "grpc://127.0.0.1:9005"
    assert "--directory_endpoint" in stack._argv("orchestrator", 9000)
    actors = stack._argv("actors", 9003)
    assert actors[actors.index("--model-registry") + 1] == "cogment://discover"


def test_a_directory_without_discover_is_refused():
    with pytest.raises(ConfigError, match=r"directory: is only used with services\.discover: true"):
        from_dict(RunConfig, {"services": {"directory": "grpc://127.0.0.1:9005"}})
    with pytest.raises(ConfigError, match="directory: expected an endpoint"):
        from_dict(RunConfig, {"services": {"discover": True, "directory": "localhost"}})
