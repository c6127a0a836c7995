"""Benchmark a Fetch step: our lean step against gymnasium-robotics' ``env.step``, side by side.

Both play the same actions from the same start state on the same simulator, in alternating
rounds (``--repeats``), timed in process CPU seconds, so load from other processes falls on both:

* **library**: ``env.step(action)`` (the simulation, then the reward, success and the observation,
  which looks the robot's joints up by name at every step), and the float32 observation;
* **ours**: ``GymRoboticsTask.step`` (the same action, simulation and callback, and the observation
  of :class:`mtasp.tasks.robotics.FetchObserver`, ids resolved once; equal bit for bit, as
  ``tests/tasks/test_robotics.py`` checks).

Usage: ``python benchmarks/fetch_env.py [--steps 1000] [--repeats 5] [--json FILE]``.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np
from common import step_args, step_parser, write_json

from mtasp.tasks import make_task
from mtasp.tasks.robotics import GymRoboticsTask


def cpu_per_step(play: Callable[[], None], steps: int) -> float:
    start = time.process_time()
    play()
    return (time.process_time() - start) / steps


def run(task_name: str, steps: int, repeats: int) -> dict[str, float]:
    task = make_task(task_name, seed=0)
    if not isinstance(task, GymRoboticsTask):
        raise SystemExit(f"{task_name} is not a Fetch task")
    start, env = task.reset(seed=0), task.env
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, size=(steps, 4)).astype(np.float32)

    def library() -> None:
        task.restore(start)
        for action in actions:
            env.step(action)[0]["observation"].astype(np.float32)

    def ours() -> None:
        task.restore(start)
        for action in actions:
            task.step(action)

    rounds: dict[str, list[float]] = {"library": [], "ours": []}
    for _ in range(repeats):
        for name, play in (("library", library), ("ours", ours)):
            rounds[name].append(cpu_per_step(play, steps))
    task.close()
    library_s, ours_s = (statistics.median(rounds[name]) for name in ("library", "ours"))
    return {"library_us_per_step": library_s * 1e6, "ours_us_per_step": ours_s * 1e6,
            "speedup": library_s / ours_s}


def main() -> None:
    args = step_args(step_parser(__doc__.splitlines()[0], ["fetch-reach", "fetch-push"]))
    results = {name: run(name, args.steps, args.repeats) for name in args.tasks}
    for name, r in results.items():
        print(f"{name}: {r['library_us_per_step']:.0f} us per library step, {r['ours_us_per_step']:.0f} us "
              f"per lean step -> {r['speedup']:.2f}x")
    write_json(args.json, results)


if __name__ == "__main__":
    main()
