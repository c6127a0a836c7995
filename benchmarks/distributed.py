"""Env steps per second of a FetchReach training run through the full Cogment stack, against
the in-process Algorithm 1 loop with the same config, and how the stack scales with the
number of trials in flight.

Each distributed run is a real ``mtasp train`` (orchestrator, model registry, environment,
actors and trainer as separate processes on 127.0.0.1); its rate is the training env steps
(``metrics.csv``) over the launcher's wall time (start-up excluded; evaluations and the
updates included, as in the in-process loop). The in-process rate is the same count over
``run_algorithm1``'s wall time. Both runs are measured here, side by side, on this machine.

    .venv/bin/python benchmarks/distributed.py --json distributed.json [--episodes 10] [--in-flight 1 2 4 8]
    .venv/bin/python benchmarks/distributed.py --lockstep-only --json lockstep.json

Target: distributed / in-process >= 0.5 at the preset's trials in flight.

Lockstep against sequential, in process (``lockstep_rollouts`` and ``stack_updates`` on,
against both off: the loop as it was), on FetchReach and on driving block, in the same
run: (1) acting alone, env steps/s of an episode's rollouts (untrained policies; episodes
of the two alternate, so load from other processes falls on both alike); (2) the whole
loop (rollouts, updates, evaluations, and building one simulator per lockstep rollout),
env steps/s over ``run_algorithm1``'s wall time, 10 FetchReach / 3 driving episodes.
Target: lockstep >= 3x sequential.

The acting figure also reports each mode's simulator share: the CPU time spent inside the
task's own methods (step, observe, reset, restore, goals) over the episode's. Lockstep
batches the policies' forward passes, not the simulators, so ``1 / share`` of the sequential
mode is the most it can gain (Amdahl): the ratio if acting cost nothing but the simulator.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from common import write_json  # noqa: E402

from mtasp.config.run import load_run_config  # noqa: E402
from mtasp.run.metrics import read_table  # noqa: E402


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="fetch-reach-quick")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    parser.add_argument("--in-flight", type=int, nargs="+", default=[1, 2, 4, 8], metavar="P")
    parser.add_argument("--json", type=Path, metavar="FILE", help="write the results here")
    parser.add_argument("--lockstep-only", action="store_true",
                        help="only the in-process lockstep-vs-sequential section")
    parser.add_argument("--lockstep-episodes", type=int, default=4,
                        help="episodes per mode of the lockstep section's acting figure")
    return parser.parse_args(argv)


SIMULATOR_METHODS = ("reset", "restore", "set_goal", "observe", "step", "achieved_goal", "goal_validity",
                     "sample_random_goal")


class SimulatorClock:
    """CPU seconds spent inside the simulator methods of the tasks it wraps (instance attributes)."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self._depth = 0  # a method calling another (step -> observe) is timed once

    def wrap(self, task) -> None:
        for name in SIMULATOR_METHODS:
            setattr(task, name, self._timed(getattr(task, name)))

    def _timed(self, method):
        def timed(*args, **kwargs):
            self._depth += 1
            started = time.process_time()
            try:
                return method(*args, **kwargs)
            finally:
                self._depth -= 1
                if self._depth == 0:
                    self.seconds += time.process_time() - started
        return timed


def acting_rates(preset: str, episodes: int) -> dict:
    """Env steps/s of an episode's rollouts, one after another and in lockstep (same policies, seeds)."""
    import numpy as np

    from mtasp.learning.learner import MTASPLearner
    from mtasp.learning.loop import _Actors, _play_episode
    from mtasp.tasks.catalog import make_task

    config = load_run_config(preset, None, []).algorithm()
    c = config.curriculum
    task = make_task(config.task)
    learner = MTASPLearner(task.spec, config, success_fn=task.is_success)
    lanes = [make_task(config.task) for _ in range(c.n_teachers * c.goals_per_teacher)]
    clocks = {"sequential": SimulatorClock(), "lockstep": SimulatorClock()}
    clocks["sequential"].wrap(task)
    for lane in lanes:
        clocks["lockstep"].wrap(lane)  # a lockstep episode plays on its lanes only
    actors = {"sequential": _Actors(learner), "lockstep": _Actors(learner, lanes)}
    steps, wall = {mode: 0 for mode in actors}, {mode: 0.0 for mode in actors}
    cpu = {mode: 0.0 for mode in actors}
    for episode in range(episodes):
        for mode, actor in actors.items():
            before = _env_steps(learner.counters)
            started, started_cpu = time.perf_counter(), time.process_time()
            _play_episode(task, actor, config, episode, np.random.default_rng(episode), [])
            wall[mode] += time.perf_counter() - started
            cpu[mode] += time.process_time() - started_cpu
            steps[mode] += _env_steps(learner.counters) - before
    rates = {mode: steps[mode] / wall[mode] for mode in actors}
    share = {mode: clocks[mode].seconds / cpu[mode] for mode in actors}
    return {"preset": preset, "episodes": episodes, "env_steps": steps, "wall_s": wall, "cpu_s": cpu,
            "env_steps_per_s": rates, "ratio": rates["lockstep"] / rates["sequential"],
            "cpu_ratio": cpu["sequential"] / cpu["lockstep"], "simulator_share": share,
            "amdahl_ceiling": 1 / share["sequential"]}


def _env_steps(counters) -> int:
    return sum(counters[f"{role}_env_steps"] for role in ("teacher", "student", "intern"))


def whole_loop_rates(preset: str, episodes: int) -> dict:
    """The whole in-process loop, as it was (both off) and with lockstep rollouts and stacked updates."""
    modes = {"sequential": ["lockstep_rollouts=false", "stack_updates=false"],
             "lockstep": ["lockstep_rollouts=true", "stack_updates=true"]}
    runs = {mode: in_process([f"curriculum.episodes={episodes}", *sets], preset)
            for mode, sets in modes.items()}
    return {"preset": preset, "episodes": episodes, "runs": runs,
            "ratio": runs["lockstep"]["env_steps_per_s"] / runs["sequential"]["env_steps_per_s"]}


def lockstep_section(episodes: int) -> dict:
    print("lockstep vs sequential, in process (one thread):", flush=True)
    out = {}
    # Whole runs long enough that building the lockstep simulators (once per run) is amortised.
    for preset, loop_episodes in (("fetch-reach-quick", 10), ("driving-block", 3)):
        acting, whole = acting_rates(preset, episodes), whole_loop_rates(preset, loop_episodes)
        out[preset] = {"acting": acting, "whole_loop": whole}
        rates, share = acting["env_steps_per_s"], acting["simulator_share"]["sequential"]
        print(f"  {preset:18s} acting: sequential {rates['sequential']:6.0f}  "
              f"lockstep {rates['lockstep']:6.0f}"
              f" env steps/s = {acting['ratio']:.2f}x (simulator {share:.0%}"
              f" of sequential acting: at most {acting['amdahl_ceiling']:.2f}x);  whole loop: "
              f"{whole['runs']['sequential']['env_steps_per_s']:6.0f} vs "
              f"{whole['runs']['lockstep']['env_steps_per_s']:6.0f} = {whole['ratio']:.2f}x", flush=True)
    return out


def in_process(overrides: list[str], preset: str) -> dict:
    from mtasp.learning.loop import run_algorithm1

    config = load_run_config(preset, None, overrides).algorithm()
    started = time.perf_counter()
    result = run_algorithm1(config)
    wall = time.perf_counter() - started
    steps = _env_steps(result.learner.counters)
    return {"env_steps": steps, "wall_s": wall, "env_steps_per_s": steps / wall}


def distributed(overrides: list[str], preset: str, in_flight: int, work: Path) -> dict:
    run_dir = work / f"p{in_flight}"
    argv = [sys.executable, "-m", "mtasp", "train", "--preset", preset, "--run-dir", str(run_dir),
            "--no-progress", *[arg for o in [*overrides, f"launcher.trials_in_flight={in_flight}"]
                               for arg in ("--set", o)]]
    started = time.perf_counter()
    done = subprocess.run(argv, cwd=REPO, capture_output=True, text=True)
    total = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"mtasp train (P={in_flight}) failed:\n{done.stderr}")
    launcher = json.loads((run_dir / "launcher_stats.json").read_text())
    steps = sum(int(row["env_steps"]) for row in read_table(run_dir, "metrics"))
    return {"trials_in_flight": in_flight, "env_steps": steps, "wall_s": launcher["wall_s"],
            "env_steps_per_s": steps / launcher["wall_s"], "total_wall_s": total,
            "startup_and_stop_s": total - launcher["wall_s"]}


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    import torch

    torch.set_num_threads(1)
    lockstep = lockstep_section(args.lockstep_episodes)
    if args.lockstep_only:
        if args.json:
            document = {"benchmark": "distributed", "lockstep": lockstep}
            write_json(args.json, document)
        return 0
    overrides = [f"curriculum.episodes={args.episodes}", *args.overrides]
    preset_p = load_run_config(args.preset, None, overrides).launcher.trials_in_flight
    baseline = in_process(overrides, args.preset)
    print(f"in-process: {baseline['env_steps_per_s']:.0f} env steps/s ({baseline['env_steps']} steps, "
          f"{baseline['wall_s']:.1f} s)", flush=True)
    runs = {}
    with tempfile.TemporaryDirectory(prefix="mtasp-bench-") as work:
        for p in sorted(set([*args.in_flight, preset_p])):
            runs[p] = distributed(overrides, args.preset, p, Path(work))
            ratio = runs[p]["env_steps_per_s"] / baseline["env_steps_per_s"]
            overhead = runs[p]["startup_and_stop_s"]
            print(f"cogment, {p} trials in flight: {runs[p]['env_steps_per_s']:.0f} env steps/s "
                  f"(ratio to in-process {ratio:.2f}; start-up and stop {overhead:.0f} s)", flush=True)
    one = runs[min(runs)]["env_steps_per_s"]
    result = {
        "benchmark": "distributed", "preset": args.preset, "overrides": overrides,
        "machine": {"platform": platform.platform(), "python": platform.python_version()},
        "in_process": baseline, "distributed": list(runs.values()),
        "ratio_at_preset_in_flight": runs[preset_p]["env_steps_per_s"] / baseline["env_steps_per_s"],
        "preset_in_flight": preset_p,
        "scaling_vs_fewest_in_flight": {str(p): r["env_steps_per_s"] / one for p, r in runs.items()},
        "target_ratio": 0.5,
        "lockstep": lockstep,
    }
    print(f"ratio at P={preset_p}: {result['ratio_at_preset_in_flight']:.2f} (target >= 0.5)")
    write_json(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
