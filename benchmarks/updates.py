"""TD3 updates per second on the CPU: the driving student and teacher, and FetchReach.

Each case fills the learner's own replay buffers with synthetic transitions of the task's
spec (sparse binary maps: a car blob, a few obstacle boxes), then times
``MTASPLearner.minibatch`` + ``TD3.update``, i.e. sampling, unpacking the bit-packed maps,
redrawing the goal channel and one TD3 step (the actor step every ``policy_delay``).
The student's step includes its demonstration minibatch and the BC term.

    .venv/bin/python benchmarks/updates.py --json updates.json [--seconds 5] [--threads 1 2]
    .venv/bin/python benchmarks/updates.py --stacked-only --json stacked.json   # the N-teacher table only

Targets: driving student >= 100 updates/s at batch 128; FetchReach >= 300/s at batch 256.
The naive full-resolution CNN (``network.map_encoder=cnn``, 3 stride-2 convs 32-64-64) is
timed beside the pooled encoder, and the ratio printed.

Stacked teachers (``mtasp.learning.stacked``): N teachers' updates per second, one by one
(``TD3.update`` per teacher, as with ``stack_updates=false``) against one stacked update
for all N, for N = 1, 2, 4, 8, 16, one thread, in the same run. The two are timed in
alternating short windows, so load from other processes falls on both alike. Each ratio is
given per wall second and per CPU second of this process (the second moves less when other
processes share the cores). Target: >= 3x at N = 8 on FetchReach.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import write_json

from mtasp.config import MTASPConfig, load_config
from mtasp.learning.learner import MTASPLearner
from mtasp.learning.maps import pack_map
from mtasp.learning.stacked import StackedTD3
from mtasp.tasks import TaskSpec, task_spec

NAIVE_CNN = ["network.map_encoder=cnn", "network.map_channels=[32,64,64]"]
CASES = [  # (label, task, role, batch, overrides)
    ("driving student, pooled", "driving-block", "student", 128, []),
    ("driving student, naive cnn", "driving-block", "student", 128, NAIVE_CNN),
    ("driving teacher, pooled", "driving-block", "teacher/0", 128, []),
    ("driving teacher, naive cnn", "driving-block", "teacher/0", 128, NAIVE_CNN),
    ("fetch-reach student", "fetch-reach", "student", 256, []),
    ("fetch-reach teacher", "fetch-reach", "teacher/0", 256, []),
]


def synthetic_transitions(spec: TaskSpec, count: int, rng: np.random.Generator, with_goal: bool) -> dict:
    """Random transitions shaped like ``spec``'s; maps are sparse like the driving maps."""
    def vectors() -> np.ndarray:
        return rng.normal(size=(count, *spec.observation.shape)).astype(np.float32)

    data = {"vector": vectors(), "next_vector": vectors(),
            "action": rng.uniform(-1, 1, (count, *spec.action.shape)).astype(np.float32),
            "reward": (rng.random(count) < 0.05).astype(np.float32),
            "terminated": rng.random(count) < 0.05, "truncated": rng.random(count) < 0.02,
            "teacher": np.zeros(count, np.int16)}
    if with_goal:
        low, high = spec.goal.low, spec.goal.high
        data["goal"] = rng.uniform(low, high, (count, *spec.goal.shape)).astype(np.float32)
    if spec.occupancy_map is not None:
        rows, cols = spec.occupancy_map.shape[-2:]
        maps = np.zeros((count, 2, rows, cols), np.uint8)
        maps[:, 1, 20:27, 30:37] = 1  # an obstacle box
        for i, (r, c) in enumerate(rng.integers(0, rows - 3, (count, 2))):
            maps[i, 0, r:r + 3, c:c + 3] = 1  # the car blob
        data["map"] = data["next_map"] = pack_map(maps)
    return data


def measure(task: str, agent: str, batch: int, overrides: list[str], threads: int, seconds: float) -> float:
    config = load_config(MTASPConfig, None, [f"task={task}", f"td3.batch_size={batch}",
                                             f"torch_threads={threads}", *overrides])
    spec = task_spec(task)
    learner = MTASPLearner(spec, config, success_fn=lambda a, d: np.zeros(np.shape(a)[:-1], bool))
    rng = np.random.default_rng(0)
    target = learner.agents[agent]
    target.add(synthetic_transitions(spec, 4096, rng, target.goal_conditioned))
    if agent == "student":
        demos = synthetic_transitions(spec, 4096, rng, True)
        learner.demos.add(learner.agents["student"].stored_form(demos))
    bc = config.curriculum.bc_weight if agent == "student" else 0.0
    for _ in range(5):  # warm-up: allocator, first-call overheads
        target.td3.update(learner.minibatch(target), bc)
    done, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        target.td3.update(learner.minibatch(target), bc)
        done += 1
    return done / (time.perf_counter() - start)


def _teachers(task: str, n: int, batch: int) -> tuple[MTASPLearner, list]:
    """A learner with ``n`` teachers, each buffer filled with its own synthetic transitions."""
    config = load_config(MTASPConfig, None, [f"task={task}", f"td3.batch_size={batch}", "torch_threads=1",
                                             f"curriculum.n_teachers={n}"])
    spec = task_spec(task)
    learner = MTASPLearner(spec, config, success_fn=lambda a, d: np.zeros(np.shape(a)[:-1], bool))
    rng = np.random.default_rng(0)
    teachers = [learner.agents[f"teacher/{k}"] for k in range(n)]
    for teacher in teachers:
        teacher.add(synthetic_transitions(spec, 4096, rng, False))
    return learner, teachers


def measure_stacked(task: str, n: int, batch: int, seconds: float) -> dict[str, float]:
    """Teacher updates/s (each teacher's update counts once): one by one vs stacked."""
    learner, teachers = _teachers(task, n, batch)
    stacked = StackedTD3([t.td3 for t in teachers])

    def one_by_one() -> None:
        for teacher in teachers:
            teacher.td3.update(learner.minibatch(teacher))

    def together() -> None:
        stacked.update([learner.minibatch(t) for t in teachers], [0.0] * n)

    elapsed = {"one_by_one": 0.0, "stacked": 0.0}
    cpu = {"one_by_one": 0.0, "stacked": 0.0}  # this process's CPU time: less disturbed by other load
    rounds = {"one_by_one": 0, "stacked": 0}
    for step in (one_by_one, together):
        for _ in range(3):  # warm-up
            step()
    window = max(seconds / 10, 0.2)
    while sum(elapsed.values()) < 2 * seconds:  # alternate windows: the load hits both alike
        for key, step in (("one_by_one", one_by_one), ("stacked", together)):
            start, start_cpu = time.perf_counter(), time.process_time()
            while time.perf_counter() - start < window:
                step()
                rounds[key] += 1
            elapsed[key] += time.perf_counter() - start
            cpu[key] += time.process_time() - start_cpu
    one, many = (rounds[k] * n / elapsed[k] for k in ("one_by_one", "stacked"))
    one_cpu, many_cpu = (rounds[k] * n / cpu[k] for k in ("one_by_one", "stacked"))
    return {"task": task, "teachers": n, "batch": batch, "one_by_one_updates_per_s": round(one, 1),
            "stacked_updates_per_s": round(many, 1), "ratio": round(many / one, 2),
            "one_by_one_updates_per_cpu_s": round(one_cpu, 1),
            "stacked_updates_per_cpu_s": round(many_cpu, 1), "cpu_ratio": round(many_cpu / one_cpu, 2)}


def stacked_table(tasks: list[str], seconds: float) -> list[dict]:
    torch.set_num_threads(1)
    rows = []
    print("stacked teacher updates (1 thread; teacher updates/s, each teacher's update counted once):")
    for task in tasks:
        batch = 256 if task.startswith("fetch") else 128
        for n in (1, 2, 4, 8, 16):
            row = measure_stacked(task, n, batch, seconds)
            rows.append(row)
            print(f"  {task:14s} N={n:2d} batch {batch}: one by one {row['one_by_one_updates_per_s']:8.1f}  "
                  f"stacked {row['stacked_updates_per_s']:8.1f}  = {row['ratio']:.2f}x  "
                  f"(per CPU second {row['cpu_ratio']:.2f}x)", flush=True)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="write the figures to this file")
    parser.add_argument("--seconds", type=float, default=5.0, help="timing window per case")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts")
    parser.add_argument("--stacked-only", action="store_true", help="only the stacked-teachers table")
    parser.add_argument("--stacked-tasks", nargs="+", default=["fetch-reach", "driving-block"],
                        help="tasks of the stacked-teachers table")
    args = parser.parse_args()
    stacked = stacked_table(args.stacked_tasks, args.seconds)
    results = []
    for threads in ([] if args.stacked_only else args.threads):
        for label, task, agent, batch, overrides in CASES:
            rate = measure(task, agent, batch, overrides, threads, args.seconds)
            results.append({"case": label, "task": task, "agent": agent, "batch": batch,
                            "threads": threads, "updates_per_s": round(rate, 1)})
            print(f"{threads} thread(s)  {label:30s} batch {batch:4d}  {rate:8.1f} updates/s", flush=True)
    if results:
        _print_encoder_ratios(results, args.threads)
    if args.json:
        meta = {"machine": platform.processor() or platform.machine(), "torch": torch.__version__,
                "seconds_per_case": args.seconds}
        document = {"meta": meta, "results": results, "stacked": stacked}
        write_json(args.json, document)
    return 0


def _print_encoder_ratios(results: list[dict], thread_counts: list[int]) -> None:
    print("\npooled encoder vs naive CNN (same batch, same threads):")
    by_key = {(r["case"], r["threads"]): r["updates_per_s"] for r in results}
    for threads in thread_counts:
        for role in ("student", "teacher"):
            fast = by_key[(f"driving {role}, pooled", threads)]
            slow = by_key[(f"driving {role}, naive cnn", threads)]
            print(f"  {threads} thread(s) driving {role}: pooled {fast:.1f} vs naive cnn {slow:.1f} updates/s"
                  f" = {fast / slow:.1f}x")


if __name__ == "__main__":
    sys.exit(main())
