"""``services.discover``: waiting until the run's services have registered in the directory.

A service accepts connections before the SDK registers it, so a port that answers is not
enough: the launcher's first trial would find no environment. :func:`wait_registered` polls
the directory until every service started here is listed (each actor role, for the actors).
"""

from __future__ import annotations

import time

import grpc
from cogment.api import directory_pb2, directory_pb2_grpc

from mtasp.errors import UserError

DISCOVER = "cogment://discover"
POLL_S = 0.1
ACTOR_ROLES = ("teacher", "student", "intern")  # the actor service registers one implementation each

# service name in the run's config -> what it registers (type, properties that must match)
_REGISTRATIONS: dict[str, list[tuple[int, dict[str, str]]]] = {
    "model_registry": [(directory_pb2.MODEL_REGISTRY_SERVICE, {})],
    "orchestrator": [(directory_pb2.TRIAL_LIFE_CYCLE_SERVICE, {})],
    "environment": [(directory_pb2.ENVIRONMENT_SERVICE, {})],
    "actors": [(directory_pb2.ACTOR_SERVICE, {"__actor_class": role}) for role in ACTOR_ROLES],
    "datalog": [(directory_pb2.DATALOG_SERVICE, {})],
}


def _missing(stub: directory_pb2_grpc.DirectorySPStub, names: list[str]) -> list[str]:
    missing = []
    for name in names:
        for kind, properties in _REGISTRATIONS[name]:
            request = directory_pb2.InquireRequest(details=directory_pb2.ServiceDetails(
                type=kind, properties=properties))
            if not list(stub.Inquire(request, timeout=5.0)):
                missing.append(name)
                break
    return missing


def wait_registered(directory: str, names: list[str], timeout_s: float) -> None:
    """Return once the directory lists every service in ``names``; UserError after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    with grpc.insecure_channel(directory.removeprefix("grpc://")) as channel:
        stub = directory_pb2_grpc.DirectorySPStub(channel)
        while True:
            try:
                missing = _missing(stub, names)
            except grpc.RpcError as error:
                raise UserError(f"the directory at {directory} does not answer: {error.details()}") from None
            if not missing:
                return
            if time.monotonic() > deadline:
                raise UserError(f"the {', '.join(missing)} service(s) did not register in the directory at"
                                f" {directory} within {timeout_s:.0f} s (see RUN/logs/)")
            time.sleep(POLL_S)
