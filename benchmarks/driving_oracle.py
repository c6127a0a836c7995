"""The driving tasks' ceiling and floor: the reachability oracle and a random policy against the horizon.

Both play the evaluation turns of a run with ``--seed`` (``mtasp.trial.plan.evaluation_seed_set``:
the same start states and goals a student is scored on), through the ordinary ``TurnMachine``,
with a long horizon; the success rate at every shorter horizon is read off the steps each win
took. This is how the presets' ``student_steps`` were chosen (docs/driving.md).

``--static-bodies rigid`` measures the tasks with their walls and obstacles as static rigid
bodies (``DrivingConfig.static_bodies``), whose contacts differ from the default's in the last bits.

Usage: ``python benchmarks/driving_oracle.py [--goals 200] [--seed 0] [--static-bodies multibody]
[--json FILE]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from common import write_json

from mtasp.learning.policy import RandomPolicy
from mtasp.seeding import generator
from mtasp.tasks.catalog import make_task
from mtasp.tasks.driving.oracle import OracleDriver, success_rate
from mtasp.tasks.driving.spec import STATIC_BODIES
from mtasp.trial.plan import evaluation_seed_set

TASKS = ("driving-block", "driving-racetrack")
HORIZONS = (100, 150, 200, 251, 300, 350, 376, 400, 450, 500, 600)


def measure(task_name: str, goals: int, seed: int, longest: int, static_bodies: str) -> dict:
    task = make_task(task_name, static_bodies=static_bodies)
    seeds = evaluation_seed_set(seed, goals)
    result = {}
    random_policy = RandomPolicy(task.spec, generator(seed, "actions"))
    drivers = (("oracle", OracleDriver(task)), ("random", random_policy))
    for name, driver in drivers:
        start = time.perf_counter()
        _, used = success_rate(task, driver, seeds, longest)
        used = np.asarray(used)
        result[name] = {
            "success_at": {str(h): float(np.mean(used <= h)) for h in HORIZONS if h <= longest},
            "steps_to_success_percentiles": {str(q): float(np.percentile(used[used <= longest], q))
                                             for q in (50, 80, 90) if np.any(used <= longest)},
            "wall_s": time.perf_counter() - start,
        }
    task.close()
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--goals", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0, help="the run seed whose evaluation set is played")
    parser.add_argument("--longest", type=int, default=max(HORIZONS))
    parser.add_argument("--static-bodies", choices=STATIC_BODIES, default="multibody",
                        help="how PyBullet holds the walls and obstacles (DrivingConfig.static_bodies)")
    parser.add_argument("--json", help="write the results to this file")
    args = parser.parse_args()
    report = {"goals": args.goals, "seed": args.seed, "control_hz": 30, "static_bodies": args.static_bodies,
              "tasks": {name: measure(name, args.goals, args.seed, args.longest, args.static_bodies)
                        for name in TASKS}}
    for name, rows in report["tasks"].items():
        for driver, row in rows.items():
            cells = "  ".join(f"{h}:{v:.2f}" for h, v in row["success_at"].items())
            print(f"{name:18s} {driver:6s} {cells}")
    write_json(args.json, report)


if __name__ == "__main__":
    main()
