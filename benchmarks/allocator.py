"""Stacked teacher updates in a fresh process, with and without the allocator thresholds.

A training process builds one learner and runs its stacked updates from the start. There,
glibc's default ``malloc`` thresholds hand the stacked activations (512 KiB each for 8
FetchReach teachers) back to the kernel on every free, and the next update page-faults them
in again (``mtasp/learning/allocator.py``). Whether that happens depends on what the process
allocated before: ``benchmarks/updates.py`` times N = 1, 2, 4 before N = 8 in one process, and
that history hides it. So each case here is a fresh child process, the two variants
alternating in rounds, and each child reports its minor page faults and CPU ms per stacked
update (after a warm-up).

    .venv/bin/python benchmarks/allocator.py --json allocator.json [--rounds 3] [--teachers 8 16]
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import write_json

VARIANTS = ("default", "thresholds")


def child(teachers: int, variant: str, updates: int) -> dict:
    """One fresh process's stacked updates: faults and CPU ms per update, after 10 warm-up updates."""
    import torch

    torch.set_num_threads(1)
    if variant == "default":
        from mtasp.learning import allocator

        allocator.keep_defaults()  # before the learner, which would set the thresholds
    from updates import _teachers

    from mtasp.learning.stacked import StackedTD3

    learner, team = _teachers("fetch-reach", teachers, 256)
    stacked = StackedTD3([t.td3 for t in team])

    def update() -> None:
        stacked.update([learner.minibatch(t) for t in team], [0.0] * teachers)

    for _ in range(10):
        update()
    before, started = resource.getrusage(resource.RUSAGE_SELF).ru_minflt, time.process_time()
    for _ in range(updates):
        update()
    cpu = time.process_time() - started
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
    return {"faults_per_update": faults / updates, "cpu_ms_per_update": 1e3 * cpu / updates}


def run_child(teachers: int, variant: str, updates: int) -> dict:
    argv = [sys.executable, __file__, "--child", str(teachers), variant, "--updates", str(updates)]
    done = subprocess.run(argv, check=True, capture_output=True, text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="write the figures to this file")
    parser.add_argument("--rounds", type=int, default=3, help="fresh processes per variant and N")
    parser.add_argument("--teachers", type=int, nargs="+", default=[8, 16])
    parser.add_argument("--updates", type=int, default=200, help="timed stacked updates per process")
    parser.add_argument("--child", nargs=2, metavar=("N", "VARIANT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(int(args.child[0]), args.child[1], args.updates)))
        return 0
    rows = []
    for teachers in args.teachers:
        runs: dict[str, list[dict]] = {v: [] for v in VARIANTS}
        for _ in range(args.rounds):  # alternate: load from other processes falls on both alike
            for variant in VARIANTS:
                runs[variant].append(run_child(teachers, variant, args.updates))
        median = {v: {k: statistics.median(r[k] for r in runs[v]) for k in runs[v][0]} for v in VARIANTS}
        ratio = median["default"]["cpu_ms_per_update"] / median["thresholds"]["cpu_ms_per_update"]
        rows.append({"task": "fetch-reach", "teachers": teachers, "batch": 256, "runs": runs,
                     "median": median, "speedup": round(ratio, 2)})
        print(f"  N={teachers:2d}: default {median['default']['faults_per_update']:7.0f} faults "
              f"{median['default']['cpu_ms_per_update']:6.2f} ms;  thresholds "
              f"{median['thresholds']['faults_per_update']:5.0f} faults "
              f"{median['thresholds']['cpu_ms_per_update']:6.2f} ms  = {ratio:.2f}x", flush=True)
    write_json(args.json, {"meta": {"machine": platform.processor() or platform.machine(),
                                    "rounds": args.rounds, "updates": args.updates}, "stacked": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
