"""``mtasp services directory`` through ``mtasp client directory`` and through the SDK, unchanged.

Real processes over 127.0.0.1: register, inquire, deregister with the official command line;
the official rules (secrets, tokens, health checks, permanent updates, persistence); the SDK's
own registration (``serve_all_registered``) and discovery (``get_model_registry_v2`` with
``cogment://discover``) against it.
"""

from __future__ import annotations

import asyncio
import re

import cogment
import pytest

from mtasp.spec import cog_settings
from tests.embedded.directory.support import start_directory
from tests.embedded.orchestrator.support import start_sdk_app
from tests.helpers.services import VENV_BIN, ServiceProcess, free_port, port_open, wait_until


@pytest.fixture
def directory(tmp_path):
    directory = start_directory(tmp_path)
    yield directory
    directory.process.stop()


def _ids(listing: str) -> list[int]:
    return [int(found) for found in re.findall(r"^Service ID \[(\d+)\]$", listing, re.MULTILINE)]


def test_register_inquire_deregister_with_the_official_command_line(directory):
    own = f"--host=127.0.0.1 --port={directory.port} --type=directory".split()
    service_id, secret = directory.register(*own, "--properties=zone=a,fast")
    listing = directory.inquire("--type=directory", "--properties=zone=a")
    assert listing.startswith("[1] Services found\n")
    assert _ids(listing) == [service_id]
    assert f"\tEndpoint [grpc://127.0.0.1:{directory.port}] SSL required [false]" in listing
    assert "\t[zone] = [a]" in listing
    assert "\t[fast] = []" in listing
    assert "\t[__registration_source] = [Cogment-Command_Line]" in listing
    assert _ids(directory.inquire(f"--service_id={service_id}")) == [service_id]
    assert _ids(directory.inquire("--type=directory", "--properties=zone=b")) == []  # all must match
    assert _ids(directory.inquire("--type=actor")) == []

    refused = directory.client("deregister", f"--service_id={service_id}", "--secret=wrong")
    assert refused.returncode == 2
    assert f"Failed to deregister service ID [{service_id}]: [Authentication failure]" in refused.stderr
    done = directory.client("deregister", f"--service_id={service_id}", f"--secret={secret}")
    assert done.returncode == 0, done.stderr
    assert directory.inquire().startswith("[0] Services found")


def test_bad_requests_are_refused_with_the_official_messages(directory):
    no_host = directory.client("register", "--port=1", "--type=actor")
    assert no_host.returncode == 2
    assert "Service registration failed [Empty host]" in no_host.stderr
    no_type = directory.client("register", "--host=h", "--port=1")
    assert no_type.returncode == 2
    assert "Invalid service type [0]" in no_type.stderr
    bad_type = directory.client("register", "--host=h", "--type=actorz")
    assert bad_type.returncode == 2
    assert "Invalid service name [actorz]" in bad_type.stderr
    both = directory.client("inquire", "--service_id=5", "--type=actor")
    assert both.returncode == 2
    assert "not both" in both.stderr


def test_a_service_that_fails_its_health_check_is_not_found(directory):
    closed = free_port()  # nothing listens there
    directory.register("--host=127.0.0.1", f"--port={closed}", "--type=environment")
    permanent_id, _ = directory.register("--host=127.0.0.1", f"--port={closed}", "--type=environment",
                                         "--permanent", "--properties=kept=1")  # never checked
    client_id, _ = directory.register("--host=client", "--protocol=cogment", "--type=actor")
    assert _ids(directory.inquire("--type=environment")) == [permanent_id]
    assert _ids(directory.inquire("--type=actor")) == [client_id]
    assert "Endpoint [cogment://client]" in directory.inquire("--type=actor")


def test_tokens_scope_registrations(directory):
    own = f"--host=127.0.0.1 --port={directory.port} --type=directory".split()
    secret_id, secret = directory.register(*own, token="team-a")
    public_id, _ = directory.register(*own)
    assert _ids(directory.inquire("--type=directory")) == [public_id]
    assert _ids(directory.inquire("--type=directory", token="team-a")) == [secret_id]
    refused = directory.client("deregister", f"--service_id={secret_id}", f"--secret={secret}")
    assert refused.returncode == 2
    assert "Authentication failure" in refused.stderr


def test_permanent_registrations_update_in_place_and_survive_a_restart(tmp_path):
    directory = start_directory(tmp_path, "directory-1")
    try:
        first, secret = directory.register("--host=a", "--port=1", "--type=datastore", "--permanent",
                                           "--properties=role=main")
        again, again_secret = directory.register("--host=b", "--port=2", "--type=datastore", "--permanent",
                                                 "--properties=role=main")
        assert (again, again_secret) == (first, secret)  # the same registration, updated
        assert "Endpoint [grpc://b:2]" in directory.inquire("--type=datastore")
    finally:
        directory.process.stop()
    restarted = start_directory(tmp_path, "directory-2", persistence_file=directory.persistence_file)
    try:
        listing = wait_until(lambda: (out := restarted.inquire("--type=datastore")) and _ids(out) and out,
                             30, "the reloaded permanent registration")
        assert _ids(listing) == [first]
        assert "Endpoint [grpc://b:2]" in listing
    finally:
        restarted.process.stop()


def test_environment_variables_configure_the_service(tmp_path):
    port = free_port()
    data = tmp_path / "from-env.data"
    process = ServiceProcess("directory-env", [str(VENV_BIN / "mtasp"), "services", "directory"], tmp_path,
                             env={"COGMENT_DIRECTORY_PORT": str(port),
                                  "COGMENT_DIRECTORY_PERSISTENCE_FILE": str(data)})
    try:
        process.wait_ready(lambda: port_open(port))
        wait_until(data.exists, 10, "the persistence file named by the environment")
    finally:
        process.stop()
    bad = ServiceProcess("directory-bad-env", [str(VENV_BIN / "mtasp"), "services", "directory"], tmp_path,
                         env={"COGMENT_DIRECTORY_PORT": "nine"})
    assert bad.wait_exit(30) == 2
    assert "COGMENT_DIRECTORY_PORT='nine' is invalid" in bad.log_text()


def test_the_sdk_registers_its_services_and_discovers_the_model_registry(tmp_path, directory):
    registry_port = free_port()
    registry = ServiceProcess("registry", [
        str(VENV_BIN / "mtasp"), "services", "model_registry", f"--port={registry_port}",
        f"--archive_dir={tmp_path / 'archive'}", f"--directory_endpoint={directory.endpoint}"], tmp_path)
    app = start_sdk_app(tmp_path, env={"COGMENT_DIRECTORY_ENDPOINT": directory.endpoint})
    try:
        registry.wait_ready(lambda: "modelregistry" in directory.inquire("--type=modelregistry"))
        wait_until(lambda: len(_ids(directory.inquire("--type=actor"))) == 3, 30,
                   "the SDK's actor registrations")
        listing = directory.inquire("--type=actor",
                                    "--properties=__actor_class=student,__implementation=scripted")
        assert "grpc://" in listing
        assert f":{app.port}]" in listing
        assert "[__registration_source] = [PythonSDK-Implicit]" in listing

        async def sdk_side() -> tuple[str, list[str]]:
            context = cogment.Context(cog_settings=cog_settings, user_id="tests", prometheus_registry=None,
                                      directory_endpoint=cogment.Endpoint(directory.endpoint))
            found = await context.get_context_directory().get_inquired_endpoint(
                cogment.Endpoint("cogment://discover/environment?__implementation=scripted"))
            registry_v2 = await context.get_model_registry_v2()  # cogment://discover: the directory
            await registry_v2.store_model("discovered", b"weights")
            return found.url, [info.name for info in await registry_v2.list_models()]
        env_url, models = asyncio.run(sdk_side())
        assert env_url.endswith(f":{app.port}")
        assert models == ["discovered"]
    finally:
        app.process.stop()
        registry.stop()
    # Stopped with SIGTERM, the registry deregistered itself.
    assert _ids(directory.inquire("--type=modelregistry")) == []
