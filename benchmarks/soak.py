"""Soak: many trials through one orchestrator, many cycles through one model registry, RSS watched.

Each process is separate, on loopback, as in production: the embedded orchestrator
(``mtasp services orchestrator``), a small SDK app serving one environment and one actor
(benchmarks/trial_loop.py's), and the model registry (``mtasp services model_registry``).

1. ``--trials N`` trials of ``--steps`` ticks, ``--concurrent P`` at a time, started through
   the one orchestrator; every trial must end exactly once (``WatchTrials``). The
   orchestrator's RSS is sampled every N/10 trials.
2. ``--cycles M`` registry cycles: publish a ``--model-mb`` MB model version, retrieve it; every
   retrieval must return the bytes published. The registry's RSS is sampled every M/10 cycles.

Growth is the last RSS sample minus the one after the first tenth (the warm-up fills caches
and pools). Usage::

    nice -n 10 .venv/bin/python benchmarks/soak.py --trials 10000 --cycles 2000 --json soak.json
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import cogment  # noqa: E402
import psutil  # noqa: E402
from common import write_json  # noqa: E402

from benchmarks.trial_loop import _params  # noqa: E402
from mtasp.spec import cog_settings  # noqa: E402
from tests.helpers.services import ServiceProcess, free_port, port_open, python_script  # noqa: E402

MIB = 2**20


def rss_mb(pid: int) -> float:
    return psutil.Process(pid).memory_info().rss / MIB


async def soak_trials(orchestrator: str, app: str, args: argparse.Namespace, pid: int) -> dict:
    """Run ``args.trials`` trials, ``args.concurrent`` at a time; count every end, sample the RSS."""
    context = cogment.Context(cog_settings=cog_settings, user_id="soak", prometheus_registry=None)
    controller = context.get_controller(cogment.Endpoint(orchestrator))
    ends: dict[str, int] = {}
    waiting: dict[str, asyncio.Future] = {}

    async def watch() -> None:
        async for info in controller.watch_trials([cogment.TrialState.ENDED]):
            ends[info.trial_id] = ends.get(info.trial_id, 0) + 1
            future = waiting.pop(info.trial_id, None)
            if future is not None and not future.done():
                future.set_result(None)

    watcher = asyncio.create_task(watch())
    await asyncio.sleep(0.2)  # the watch stream is open before the first trial can end
    slots = asyncio.Semaphore(args.concurrent)
    samples, refused, every = [], 0, max(1, args.trials // 10)
    started = time.perf_counter()

    async def one(index: int) -> None:
        nonlocal refused
        async with slots:
            trial_id = f"soak-{index}"
            ended = waiting[trial_id] = asyncio.get_running_loop().create_future()
            got = await controller.start_trial(trial_id_requested=trial_id,
                                               trial_params=_params(app, args.steps))
            if got != trial_id:
                refused += 1
                waiting.pop(trial_id, None)
                return
            await asyncio.wait_for(ended, 120)
        if (index + 1) % every == 0:
            samples.append({"trials": index + 1, "rss_mb": round(rss_mb(pid), 1),
                            "s": round(time.perf_counter() - started, 1)})

    await asyncio.gather(*(one(i) for i in range(args.trials)))
    elapsed = time.perf_counter() - started
    watcher.cancel()
    once = sum(1 for count in ends.values() if count == 1)
    return {"trials": args.trials, "concurrent": args.concurrent, "steps": args.steps,
            "ended_exactly_once": once, "ended_more_than_once": sum(1 for c in ends.values() if c > 1),
            "refused": refused, "seconds": round(elapsed, 1), "trials_per_s": round(args.trials / elapsed, 1),
            "rss": samples, "rss_growth_mb": _growth(samples)}


async def soak_registry(registry_url: str, args: argparse.Namespace, pid: int) -> dict:
    """``args.cycles`` publish + retrieve cycles of one model; every retrieval checked."""
    context = cogment.Context(cog_settings=cog_settings, user_id="soak", prometheus_registry=None)
    registry = await context.get_model_registry_v2(cogment.Endpoint(registry_url))
    size = int(args.model_mb * MIB)
    samples, wrong, every = [], 0, max(1, args.cycles // 10)
    started = time.perf_counter()
    for cycle in range(args.cycles):
        data = cycle.to_bytes(4, "little") * (size // 4)
        info = await registry.publish_model("soak", data, {"cycle": str(cycle)})
        wrong += int(await registry.retrieve_model("soak", info.iteration) != data)
        if (cycle + 1) % every == 0:
            samples.append({"cycles": cycle + 1, "rss_mb": round(rss_mb(pid), 1),
                            "s": round(time.perf_counter() - started, 1)})
    elapsed = time.perf_counter() - started
    return {"cycles": args.cycles, "model_mb": args.model_mb, "wrong_retrievals": wrong,
            "seconds": round(elapsed, 1), "cycles_per_s": round(args.cycles / elapsed, 1),
            "rss": samples, "rss_growth_mb": _growth(samples)}


def _growth(samples: list[dict]) -> float:
    return round(samples[-1]["rss_mb"] - samples[0]["rss_mb"], 1) if len(samples) > 1 else 0.0


def start_services(logs: Path) -> tuple[list[ServiceProcess], dict[str, str]]:
    app_port, orchestrator_port, registry_port = free_port(), free_port(), free_port()
    status = logs / "orchestrator.status"
    mtasp = str(REPO / ".venv" / "bin" / "mtasp")
    app = ServiceProcess("app", python_script(REPO / "benchmarks" / "trial_loop.py", "--serve-app",
                                              str(app_port)), logs)
    orchestrator = ServiceProcess("orchestrator", [
        mtasp, "services", "orchestrator", f"--lifecycle_port={orchestrator_port}",
        f"--actor_port={orchestrator_port}", f"--status_file={status}", "--log_level=warning"], logs)
    registry = ServiceProcess("registry", [
        mtasp, "services", "model_registry", "--port", str(registry_port),
        "--archive_dir", str(logs / "archive"), "--log_level", "warning"], logs)
    app.wait_ready(lambda: port_open(app_port))
    orchestrator.wait_ready(lambda: status.exists() and "R" in status.read_text())
    registry.wait_ready(lambda: port_open(registry_port))
    urls = {"app": f"grpc://127.0.0.1:{app_port}", "orchestrator": f"grpc://127.0.0.1:{orchestrator_port}",
            "registry": f"grpc://127.0.0.1:{registry_port}"}
    return [app, orchestrator, registry], urls


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=10_000)
    parser.add_argument("--concurrent", type=int, default=8)
    parser.add_argument("--steps", type=int, default=5, help="ticks per trial")
    parser.add_argument("--cycles", type=int, default=2_000, help="registry publish + retrieve cycles")
    parser.add_argument("--model-mb", type=float, default=1.0)
    parser.add_argument("--json", type=Path, help="write the figures to this file")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    logs = Path(tempfile.mkdtemp(prefix="soak-"))
    processes, urls = start_services(logs)
    try:
        _, orchestrator, registry = processes
        trials = asyncio.run(soak_trials(urls["orchestrator"], urls["app"], args, orchestrator.pid))
        cycles = asyncio.run(soak_registry(urls["registry"], args, registry.pid))
        alive = {process.name: process.alive() for process in processes}
    finally:
        for process in processes:
            process.stop()
    figures = {"trials": trials, "registry": cycles, "services_alive_at_the_end": alive,
               "cpu_count": psutil.cpu_count(), "load_average_1min": psutil.getloadavg()[0],
               "command": " ".join(sys.argv)}
    print(f"trials: {trials['trials']} ({trials['concurrent']} at a time, {trials['steps']} ticks), "
          f"{trials['ended_exactly_once']} ended exactly once, {trials['refused']} refused, "
          f"{trials['trials_per_s']} trials/s; orchestrator RSS "
          f"{' '.join(str(s['rss_mb']) for s in trials['rss'])} MB, growth {trials['rss_growth_mb']} MB")
    print(f"registry: {cycles['cycles']} cycles of {cycles['model_mb']} MB, "
          f"{cycles['wrong_retrievals']} wrong, {cycles['cycles_per_s']} cycles/s; registry RSS "
          f"{' '.join(str(s['rss_mb']) for s in cycles['rss'])} MB, growth {cycles['rss_growth_mb']} MB; "
          f"services alive: {alive}")
    write_json(args.json, figures)
    whole = trials["ended_exactly_once"] == args.trials and not cycles["wrong_retrievals"]
    ok = whole and all(alive.values())
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
