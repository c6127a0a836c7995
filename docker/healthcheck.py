"""Container healthcheck: exit 0 once every ``HOST:PORT`` given answers a gRPC health check.

``python docker/healthcheck.py 127.0.0.1:9001`` calls ``grpc.health.v1.Health/Check`` (the
standard gRPC health protocol, served by every MT-ASP service and embedded Cogment service)
and needs ``SERVING``; a port bound by something else, or a server that is not ready, fails.
"""

from __future__ import annotations

import sys

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

TIMEOUT_S = 3.0


def serving(address: str, timeout_s: float = TIMEOUT_S) -> str:
    """"" when the server at ``address`` says SERVING; else what is wrong."""
    with grpc.insecure_channel(address) as channel:
        try:
            stub = health_pb2_grpc.HealthStub(channel)
            reply = stub.Check(health_pb2.HealthCheckRequest(), timeout=timeout_s)
        except grpc.RpcError as error:
            return f"no gRPC health check answer at {address}: {error.code().name}"
    if reply.status != health_pb2.HealthCheckResponse.SERVING:
        return f"{address} is {health_pb2.HealthCheckResponse.ServingStatus.Name(reply.status)}"
    return ""


def main(argv: list[str]) -> int:
    if not argv:
        print("usage: python docker/healthcheck.py HOST:PORT [HOST:PORT ...]", file=sys.stderr)
        return 2
    problems = [problem for address in argv if (problem := serving(address))]
    for problem in problems:
        print(f"healthcheck: {problem}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
