"""Latency of the model registry against plain files, for a 1 MB and a 50 MB model.

Starts ``mtasp services model_registry`` as a separate process on loopback and, through the
Cogment SDK client, times:

- publish + retrieve (the cache path: what a trainer and its actors do every update), against
  the baseline of writing the same bytes to a file and reading them back;
- store + retrieve (the archive path, fsynced), against writing with fsync and reading back.

The retrieval is also timed with a raw gRPC stub that joins the chunks once: the SDK's
``retrieve_model`` concatenates them one by one (``model += chunk``), which is quadratic
and dominates for large models. Each figure is the median of ``--repeats`` runs after one
warm-up run; the ratio is registry (SDK send + SDK retrieve) / baseline. Usage::

    .venv/bin/python benchmarks/model_registry.py [--repeats 5] [--json results.json]
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import cogment
import cogment.api.model_registry_pb2 as registry_api
import cogment.api.model_registry_pb2_grpc as registry_grpc
import grpc
from common import write_json

from mtasp.spec.generated import cog_settings

SIZES = {"1 MB": 1_000_000, "50 MB": 50_000_000}
START_TIMEOUT_S = 60.0
_LISTENING = re.compile(r"model registry listening on \S+:(\d+)")


def start_registry(archive_dir: Path) -> tuple[subprocess.Popen[str], int]:
    """Run the registry on a free port and return it once it listens."""
    command = [str(Path(sys.executable).with_name("mtasp")), "services", "model_registry",
               "--port", "0", "--archive_dir", str(archive_dir)]
    process = subprocess.Popen(command, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    port: list[int] = []
    ready = threading.Event()

    def read_log() -> None:
        assert process.stderr is not None
        for line in process.stderr:
            match = _LISTENING.search(line)
            if match and not port:
                port.append(int(match.group(1)))
                ready.set()
        ready.set()

    threading.Thread(target=read_log, daemon=True).start()
    if not ready.wait(START_TIMEOUT_S) or not port:
        process.kill()
        raise SystemExit(f"the model registry did not start (exit code {process.poll()})")
    return process, port[0]


def file_round_trip(path: Path, data: bytes, durable: bool) -> float:
    """Seconds to write ``data`` to ``path`` (fsynced if ``durable``) and read it back."""
    start = time.perf_counter()
    with open(path, "wb") as file:
        file.write(data)
        if durable:
            file.flush()
            os.fsync(file.fileno())
    read = path.read_bytes()
    elapsed = time.perf_counter() - start
    assert read == data
    return elapsed


async def timed(step: Callable[[], Awaitable[Any]]) -> tuple[float, Any]:
    start = time.perf_counter()
    result = await step()
    return time.perf_counter() - start, result


async def raw_retrieve(stub: registry_grpc.ModelRegistrySPStub, name: str, version: int) -> bytes:
    request = registry_api.RetrieveVersionDataRequest(model_id=name, version_number=version)
    return b"".join([chunk.data_chunk async for chunk in stub.RetrieveVersionData(request)])


async def registry_round_trip(registry: Any, stub: registry_grpc.ModelRegistrySPStub, name: str,
                              data: bytes, store: bool) -> dict[str, float]:
    """Seconds to send ``data`` as a new version and to retrieve it, through the SDK (and raw)."""
    send = registry.store_model if store else registry.publish_model
    send_s, info = await timed(lambda: send(name, data))
    retrieve_s, retrieved = await timed(lambda: registry.retrieve_model(name, info.iteration))
    raw_s, raw = await timed(lambda: raw_retrieve(stub, name, info.iteration))
    assert retrieved == data
    assert raw == data
    return {"send_s": send_s, "retrieve_s": retrieve_s, "retrieve_raw_s": raw_s,
            "total_s": send_s + retrieve_s}


async def measure(port: int, scratch: Path, repeats: int) -> list[dict[str, Any]]:
    logging.basicConfig(level=logging.WARNING)  # the SDK warns when no logging is set up
    context = cogment.Context(user_id="benchmark", cog_settings=cog_settings, prometheus_registry=None)
    registry = await context.get_model_registry_v2(cogment.Endpoint(f"grpc://127.0.0.1:{port}"))
    async with grpc.aio.insecure_channel(f"127.0.0.1:{port}",
                                         options=[("grpc.max_receive_message_length", 8 << 20)]) as channel:
        return await _measure_all(registry, registry_grpc.ModelRegistrySPStub(channel), scratch, repeats)


async def _measure_all(registry: Any, stub: registry_grpc.ModelRegistrySPStub, scratch: Path,
                       repeats: int) -> list[dict[str, Any]]:
    results = []
    for label, size in SIZES.items():
        data = os.urandom(size)
        for store in (False, True):
            name = f"bench-{size}-{'store' if store else 'publish'}"
            await registry_round_trip(registry, stub, name, data, store)  # warm-up
            file_round_trip(scratch / "baseline.bin", data, durable=store)
            runs = [await registry_round_trip(registry, stub, name, data, store) for _ in range(repeats)]
            baseline = [file_round_trip(scratch / "baseline.bin", data, durable=store)
                        for _ in range(repeats)]
            median = {key: statistics.median(run[key] for run in runs) for key in runs[0]}
            baseline_s = statistics.median(baseline)
            results.append({
                "size": label, "bytes": size, "path": "store" if store else "publish",
                "baseline": "file write+fsync+read" if store else "file write+read",
                **median, "baseline_s": baseline_s, "ratio": median["total_s"] / baseline_s,
                "repeats": repeats,
            })
    return results


def print_table(results: list[dict[str, Any]]) -> None:
    print(f"{'model':>6} {'path':>8} {'send ms':>9} {'retrieve ms':>12} {'(raw) ms':>9} {'total ms':>9}"
          f" {'file ms':>8} {'ratio':>7}")
    for row in results:
        ms = {key: value * 1e3 for key, value in row.items() if key.endswith("_s")}
        print(f"{row['size']:>6} {row['path']:>8} {ms['send_s']:9.1f} {ms['retrieve_s']:12.1f}"
              f" {ms['retrieve_raw_s']:9.1f} {ms['total_s']:9.1f} {ms['baseline_s']:8.1f}"
              f" {row['ratio']:6.1f}x")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="runs per measurement (median reported)")
    parser.add_argument("--json", type=Path, help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="mtasp-registry-bench-") as scratch:
        process, port = start_registry(Path(scratch) / "archive")
        try:
            results = asyncio.run(measure(port, Path(scratch), args.repeats))
        finally:
            process.terminate()
            process.wait(timeout=30)
    print_table(results)
    write_json(args.json, {"benchmark": "model_registry", "results": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
