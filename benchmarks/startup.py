"""How long the Cogment stack takes to start and to stop, and what the start-up is made of.

Each run is a real 1-episode ``mtasp train --preset fetch-reach-quick`` (every service a
process on 127.0.0.1); its ``RUN/timings.json`` gives, from spawning the services:

* ``services_ready_s``: every service accepts connections (the trainer serves only once its
  initial weights are checkpointed and published, so this includes the trainer's start);
* ``first_trial_s``: the launcher started the first trial;
* ``stop_s``: the stop, tier by tier (the trainer drains and writes its results first).

The CPU seconds of all the run's processes come from ``getrusage(RUSAGE_CHILDREN)``: on two
shared cores the services' imports compete, so their sum bounds the start-up too. The
components (each a fresh interpreter, timed end to end) show the floor: the trainer and the
actors both import torch, and the trainer's first ``torch.optim.Adam`` imports ``torch._dynamo``.

    .venv/bin/python benchmarks/startup.py --json startup.json [--runs 3]

Target (issue 11): start-up and stop under 3 s.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import write_json

REPO = Path(__file__).resolve().parents[1]
COMPONENTS = {
    "python": "pass",
    "import torch": "import torch",
    "torch + first Adam": "import torch; torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))])",
    "import matplotlib.pyplot": "import matplotlib; matplotlib.use('Agg'); import matplotlib.pyplot",
    "import cogment": "import cogment",
    "import the trainer": "import mtasp.app.trainer.__main__",
    "import the actors": "import mtasp.app.actors.__main__",
    "import the environment": "import mtasp.app.environment.__main__",
}


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="1-episode runs (the median is reported)")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error("--runs must be >= 1")
    return args


def cpu_of_children() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def one_run(work: Path, index: int) -> dict:
    run_dir = work / f"run{index}"
    argv = [sys.executable, "-m", "mtasp", "train", "--preset", "fetch-reach-quick",
            "--run-dir", str(run_dir), "--no-progress", "--set", "curriculum.episodes=1"]
    cpu, started = cpu_of_children(), time.perf_counter()
    done = subprocess.run(argv, cwd=REPO, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - started, cpu_of_children() - cpu
    if done.returncode != 0:
        raise SystemExit(f"mtasp train failed:\n{done.stderr}")
    timings = json.loads((run_dir / "timings.json").read_text())
    return {**timings, "end_to_end_s": round(wall, 3), "cpu_s": round(cpu, 3)}


def component_s(code: str, repeats: int = 3) -> float:
    """The median wall time of a fresh interpreter running ``code``."""
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True)
        times.append(time.perf_counter() - started)
    return round(statistics.median(times), 3)


def median_of(runs: list[dict], key: str) -> float:
    return round(statistics.median(run[key] for run in runs), 3)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="mtasp-startup-") as work:
        runs = [one_run(Path(work), i) for i in range(args.runs)]
    for i, run in enumerate(runs):
        print(f"run {i}: services ready {run['services_ready_s']:.2f} s, "
              f"first trial {run['first_trial_s']:.2f} s, stop {run['stop_s']:.2f} s {run['stop_tiers_s']}; "
              f"{run['end_to_end_s']:.1f} s end to end, {run['cpu_s']:.1f} CPU s", flush=True)
    components = {name: component_s(code) for name, code in COMPONENTS.items()}
    for name, seconds in components.items():
        print(f"  {name:28s} {seconds:6.2f} s", flush=True)
    first_trial, stop = median_of(runs, "first_trial_s"), median_of(runs, "stop_s")
    print(f"median: first trial {first_trial:.2f} s after the services spawn, stop {stop:.2f} s; "
          f"together {first_trial + stop:.2f} s (target < 3 s)", flush=True)
    write_json(args.json, {
        "benchmark": "startup",
        "machine": {"platform": platform.platform(), "python": platform.python_version()},
        "runs": runs, "components_s": components,
        "median": {"services_ready_s": median_of(runs, "services_ready_s"), "first_trial_s": first_trial,
                   "stop_s": stop, "start_and_stop_s": round(first_trial + stop, 3)},
        "target_s": 3.0})
    return 0


if __name__ == "__main__":
    sys.exit(main())
