"""Health checks of the registrations, as the official directory does them (``healthCheck.go``).

A Cogment service is asked for ``Status(overall_load)`` on its own gRPC service (``Version``
for older ones); another service gets a TCP connect. A permanent registration and a
``cogment://`` one are always healthy. A registration is checked when it is made and then at
most once a minute; a scan every 5 s removes those that failed 3 checks in a row (and, at
start, those reloaded from the persistence file that fail their first check).
"""

from __future__ import annotations

import asyncio
import logging
import time

import grpc
from cogment.api import common_pb2, directory_pb2

from mtasp.embedded.directory.database import Database, Record
from mtasp.embedded.directory.endpoints import GRPC_SERVICES

log = logging.getLogger("mtasp.directory")

SCAN_PERIOD_S = 5.0
CHECK_PERIOD_NS = 60 * 10**9
MAX_FAILED_CHECKS = 3
CHECK_ROUNDS = 3
COGMENT_CHECK_TIMEOUT_S = 2.0
TCP_CHECK_TIMEOUT_S = 5.0
UNSERVICEABLE_LOAD = 255


async def check(record: Record, rounds: int = CHECK_ROUNDS) -> bool:
    """Check ``record`` now and update its health fields; True when healthy."""
    record.last_check_ns = time.time_ns()
    healthy = await _probe(record, rounds)
    record.failed_checks = 0 if healthy else record.failed_checks + 1
    if not healthy:
        log.debug("service %d failed health check %d", record.service_id, record.failed_checks)
    return healthy


async def _probe(record: Record, rounds: int) -> bool:
    endpoint = record.endpoint
    if record.permanent or endpoint.protocol not in (directory_pb2.ServiceEndpoint.GRPC,
                                                     directory_pb2.ServiceEndpoint.GRPC_SSL):
        return True
    service = GRPC_SERVICES.get(record.details.type)
    address = f"{endpoint.host}:{endpoint.port}"
    timeout = COGMENT_CHECK_TIMEOUT_S if service else TCP_CHECK_TIMEOUT_S
    for _ in range(rounds):
        if service is None or endpoint.protocol == directory_pb2.ServiceEndpoint.GRPC_SSL:
            if await _tcp_check(endpoint.host, endpoint.port, timeout):
                return True
        else:
            load = await _cogment_status(address, service, timeout)
            if load is not None:
                record.load = load
                return True
            record.load = UNSERVICEABLE_LOAD
        timeout *= 2
    return False


async def _tcp_check(host: str, port: int, timeout: float) -> bool:
    try:
        _, writer = await asyncio.wait_for(asyncio.open_connection(host, port), timeout)
    except OSError:  # TimeoutError included
        return False
    writer.close()
    return True


async def _cogment_status(address: str, service: str, timeout: float) -> int | None:
    """The service's ``overall_load`` (0 when it answers Version only), None when it is down."""
    async with grpc.aio.insecure_channel(address) as channel:
        status = channel.unary_unary(f"/{service}/Status",
                                     request_serializer=common_pb2.StatusRequest.SerializeToString,
                                     response_deserializer=common_pb2.StatusReply.FromString)
        try:
            reply = await status(common_pb2.StatusRequest(names=["overall_load"]), timeout=timeout)
            text = reply.statuses.get("overall_load", "0")
            return int(text) if text.isdigit() and int(text) < 256 else 0
        except grpc.aio.AioRpcError:
            pass
        version = channel.unary_unary(f"/{service}/Version",
                                      request_serializer=common_pb2.VersionRequest.SerializeToString,
                                      response_deserializer=common_pb2.VersionInfo.FromString)
        try:
            await version(common_pb2.VersionRequest(), timeout=timeout / 2)
            return 0
        except grpc.aio.AioRpcError:
            return None


async def scan_forever(database: Database) -> None:
    """Check the registrations due for a check and drop the ones that keep failing."""
    first = True
    while True:
        now = time.time_ns()
        due = [r for r in database.records.values() if now - r.last_check_ns >= CHECK_PERIOD_NS]
        results = await asyncio.gather(*(check(record) for record in due))
        for record, healthy in zip(due, results, strict=True):
            if not healthy and (first or record.failed_checks >= MAX_FAILED_CHECKS):
                database.remove(record.service_id)
                log.info("service %d removed after failing %s", record.service_id,
                         "its initial health check" if first else "several health checks")
        first = False
        await asyncio.sleep(SCAN_PERIOD_S)
