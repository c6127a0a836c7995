"""Benchmark the driving env: analytic occupancy map vs a camera-rendered one, restore vs rebuild.

Both sides run in the same process on the same scene, interleaved over ``--repeats`` rounds,
and the report gives medians and their ratios:

* **step**: one control step with its 75x75x3 map - ours (``DrivingTask.step``, analytic map)
  against the authors' approach (the same physics step, then a top-down ``getCameraImage``
  with TinyRenderer whose segmentation mask becomes the car / obstacle channels);
* **reset to s0**: ``DrivingTask.restore`` (moving the bodies back; a layout seen before, and the
  from-bytes path of a fresh process) against rebuilding the scene (a new task whose world is
  built from scratch, then placed at s0).

Usage: ``python benchmarks/driving_env.py [--steps 1000] [--repeats 5] [--json FILE]``.
"""

from __future__ import annotations

import json
import math
import statistics
import time

import numpy as np
import pybullet as pb
from common import step_args, step_parser

from mtasp.tasks import make_task
from mtasp.tasks.driving.task import DrivingTask


class CameraMap:
    """The occupancy map from a top-down camera, as the authors' env draws it."""

    def __init__(self, task: DrivingTask, height: float = 30.0) -> None:
        self.task = task
        half = task.arena.map_half
        rows, cols = task.spec.map_grid.size
        self.size = (cols, rows)
        self.view = pb.computeViewMatrix([0, 0, height], [0, 0, 0], [0, 1, 0])
        self.projection = pb.computeProjectionMatrixFOV(2 * math.degrees(math.atan(half / height)), 1.0,
                                                        1.0, height + 10.0)
        self.obstacles = np.array(task.obstacle_bodies + task.wall_bodies)

    def __call__(self) -> np.ndarray:
        _, _, _, _, seg = pb.getCameraImage(*self.size, self.view, self.projection,
                                            renderer=pb.ER_TINY_RENDERER, physicsClientId=self.task.client)
        seg = np.asarray(seg).reshape(self.size[1], self.size[0])
        maps = np.zeros((3, *seg.shape), dtype=np.uint8)
        maps[0] = seg == self.task.car.body
        maps[1] = np.isin(seg, self.obstacles)
        return maps


def time_steps(task: DrivingTask, actions: np.ndarray, camera: CameraMap | None) -> float:
    """Control steps per second, map included."""
    start = time.perf_counter()
    if camera is None:
        for action in actions:
            task.step(action)
    else:
        for action in actions:
            task.car.apply(*action)
            pb.stepSimulation(physicsClientId=task.client)
            camera()
    return len(actions) / (time.perf_counter() - start)


def time_resets(task: DrivingTask, state, count: int) -> tuple[float, float, float]:
    """Seconds per restore (cached snapshot), per restore from bytes, per rebuild."""
    start = time.perf_counter()
    for _ in range(count):
        task.restore(state)
    cached = (time.perf_counter() - start) / count
    from_bytes, rebuild = [], []
    for _ in range(max(count // 20, 3)):
        fresh = make_task(task.spec.name)
        start = time.perf_counter()
        fresh.restore(state)
        from_bytes.append(time.perf_counter() - start)
        fresh.close()
        start = time.perf_counter()
        rebuilt = make_task(task.spec.name)
        rebuilt.restore(state)
        rebuild.append(time.perf_counter() - start)
        rebuilt.close()
    return cached, statistics.median(from_bytes), statistics.median(rebuild)


def run(task_name: str, steps: int, repeats: int) -> dict[str, float]:
    task = make_task(task_name, seed=0)
    state = task.reset(seed=0)
    task.set_goal(task.sample_random_goal(np.random.default_rng(0)))
    camera = CameraMap(task)
    actions = np.random.default_rng(1).uniform(task.spec.action.low, task.spec.action.high, (steps, 2))
    ours, cams, cached, from_bytes, rebuild = [], [], [], [], []
    for _ in range(repeats):
        task.restore(state)
        ours.append(time_steps(task, actions, None))
        task.restore(state)
        cams.append(time_steps(task, actions, camera))
        c, b, r = time_resets(task, state, 200)
        cached.append(c)
        from_bytes.append(b)
        rebuild.append(r)
    task.close()
    result = {
        "steps_per_s_analytic_map": statistics.median(ours),
        "steps_per_s_camera_map": statistics.median(cams),
        "restore_us": 1e6 * statistics.median(cached),
        "restore_from_bytes_us": 1e6 * statistics.median(from_bytes),
        "rebuild_ms": 1e3 * statistics.median(rebuild),
    }
    result["step_speedup"] = result["steps_per_s_analytic_map"] / result["steps_per_s_camera_map"]
    result["restore_speedup"] = 1e3 * result["rebuild_ms"] / result["restore_us"]
    result["restore_from_bytes_speedup"] = 1e3 * result["rebuild_ms"] / result["restore_from_bytes_us"]
    return result


def main() -> None:
    args = step_args(step_parser(__doc__.splitlines()[0], ["driving-block", "driving-racetrack"]))
    results = {name: run(name, args.steps, args.repeats) for name in args.tasks}
    for name, r in results.items():
        print(f"{name}: step with map {r['steps_per_s_analytic_map']:.0f}/s analytic vs "
              f"{r['steps_per_s_camera_map']:.0f}/s camera -> {r['step_speedup']:.1f}x (target >= 10x)")
        print(f"{name}: reset to s0 {r['restore_us']:.1f} us restore ({r['restore_from_bytes_us']:.1f} us "
              f"from bytes) vs {r['rebuild_ms']:.2f} ms rebuild -> {r['restore_speedup']:.0f}x "
              f"({r['restore_from_bytes_speedup']:.0f}x) (target >= 100x)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
