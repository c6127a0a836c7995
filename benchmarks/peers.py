"""Ours against Stable-Baselines3 TD3+HER on FetchReach: same machine, one thread, one run.

SB3 is a benchmark-only dependency (``requirements-bench.txt``; ``make bench`` installs it).

    .venv/bin/python benchmarks/peers.py --json peers.json [--seconds 6] [--loop-steps 3000]

1. **TD3 updates/s** at batch 256, networks 64x64 and 256x256. Ours: the goal-conditioned
   student's ``TD3.update`` on a minibatch from its replay (plain TD3: no demonstrations, no
   BC), as in the no-curriculum baseline; SB3: ``TD3.train(gradient_steps=1)`` on a
   ``HerReplayBuffer`` filled by FetchReach episodes (it relabels goals while sampling).
   Both do a critic step per update and an actor step every second one. The two are timed
   in alternating windows, so load from other processes falls on both alike. Each
   update's FLOPs are counted by ``torch.utils.flop_counter`` and the achieved GFLOP/s set
   against the single-thread matmul rate measured here (256x256x256 float32), the limit.
   Targets: >= 2x at 64x64, >= 1.0x at 256x256.
2. **The full training loop's env steps/s**, one update per env step: SB3 ``learn`` (one
   gradient step per env step) against our in-process loop's body (``run_algorithm1``
   without its evaluations) in its TD3+HER form (the no-curriculum baseline, 8 goals of 50
   steps per episode, 400 updates) and in its MT-ASP form (4 teachers, lockstep rollouts,
   stacked updates, each agent updated once per env step of its own). An episode of ours
   and 400 steps of SB3 alternate until ours has run ``--loop-steps``. Ours ends an attempt
   on success, so its student is given one update per student env step actually taken in
   the episode. Updates per env step are reported for each. Target >= 1.5x.

The machine's cores are shared: absolute figures move with the load; the ratios are the result.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import write_json

from mtasp.config import MTASPConfig, load_config
from mtasp.learning.allocator import keep_freed_memory
from mtasp.learning.learner import MTASPLearner
from mtasp.tasks import task_spec

BATCH = 256
SIZES = ((64, 64), (256, 256))
GYM_ID = "FetchReach-v4"


def matmul_gflops(size: int = 256, seconds: float = 1.0) -> float:
    """The single-thread float32 matmul rate: the ceiling for these networks' arithmetic."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    for _ in range(10):
        a @ b
    done, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        a @ b
        done += 1
    return done * 2 * size ** 3 / (time.perf_counter() - start) / 1e9


def flops_of(step: Callable[[], None], repeats: int = 2) -> float:
    """FLOPs per call of ``step`` (the mean of ``repeats`` calls: the actor step is every second)."""
    with FlopCounterMode(display=False) as counter:
        for _ in range(repeats):
            step()
    return counter.get_total_flops() / repeats


# --------------------------------------------------------------------------- ours


def our_update(hidden: tuple[int, int]) -> Callable[[], None]:
    """One TD3 update of our goal-conditioned student, its replay filled with FetchReach-shaped data."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from updates import synthetic_transitions

    config = load_config(MTASPConfig, None, ["task=fetch-reach", f"td3.batch_size={BATCH}", "torch_threads=1",
                                             f"network.hidden_sizes=[{hidden[0]},{hidden[1]}]",
                                             "curriculum.mode=none", "curriculum.bc_weight=0"])
    spec = task_spec("fetch-reach")
    learner = MTASPLearner(spec, config, success_fn=lambda a, d: np.zeros(np.shape(a)[:-1], bool))
    student = learner.agents["student"]
    student.add(synthetic_transitions(spec, 10_000, np.random.default_rng(0), True))

    def step() -> None:
        student.td3.update(learner.minibatch(student), 0.0)

    return step


# --------------------------------------------------------------------------- SB3


def sb3_model(hidden: tuple[int, int], seed: int, learning_starts: int):
    import gymnasium as gym
    import gymnasium_robotics
    from stable_baselines3 import TD3, HerReplayBuffer
    from stable_baselines3.common.noise import NormalActionNoise

    gym.register_envs(gymnasium_robotics)
    env = gym.make(GYM_ID)
    noise = NormalActionNoise(np.zeros(4), 0.2 * np.ones(4))
    return TD3("MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
               replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
               batch_size=BATCH, learning_starts=learning_starts, train_freq=1, gradient_steps=1,
               action_noise=noise, policy_kwargs={"net_arch": list(hidden)}, device="cpu", seed=seed,
               verbose=0)


def sb3_update(hidden: tuple[int, int]) -> Callable[[], None]:
    """One SB3 TD3+HER gradient step, its buffer filled by 20 FetchReach episodes (no training)."""
    model = sb3_model(hidden, seed=0, learning_starts=10**9)
    model.learn(total_timesteps=1000)  # fills the buffer; learning has not started

    def step() -> None:
        model.train(gradient_steps=1, batch_size=BATCH)

    return step


# --------------------------------------------------------------------------- measurements


def alternate(steps: dict[str, Callable[[], None]], seconds: float) -> dict[str, float]:
    """Calls per second of each step, timed in alternating short windows."""
    for step in steps.values():
        for _ in range(5):
            step()
    done = dict.fromkeys(steps, 0)
    elapsed = dict.fromkeys(steps, 0.0)
    window = max(seconds / 8, 0.25)
    while min(elapsed.values()) < seconds:
        for name, step in steps.items():
            start = time.perf_counter()
            while time.perf_counter() - start < window:
                step()
                done[name] += 1
            elapsed[name] += time.perf_counter() - start
    return {name: done[name] / elapsed[name] for name in steps}


def update_rates(seconds: float, peak: float) -> list[dict]:
    rows = []
    for hidden in SIZES:
        steps = {"ours": our_update(hidden), "sb3": sb3_update(hidden)}
        flops = {name: flops_of(step) for name, step in steps.items()}
        rates = alternate(steps, seconds)
        row = {"hidden": list(hidden), "batch": BATCH, "matmul_peak_gflops": round(peak, 1)}
        for name in steps:
            gflops = rates[name] * flops[name] / 1e9
            row[name] = {"updates_per_s": round(rates[name], 1),
                         "mflop_per_update": round(flops[name] / 1e6, 2),
                         "gflops": round(gflops, 2), "fraction_of_peak": round(gflops / peak, 3)}
        row["ratio"] = round(rates["ours"] / rates["sb3"], 2)
        rows.append(row)
        print(f"  {hidden[0]}x{hidden[1]}: ours {rates['ours']:7.1f}  sb3 {rates['sb3']:7.1f} updates/s"
              f" = {row['ratio']:.2f}x;  GFLOP/s ours {row['ours']['gflops']:.1f}, "
              f"sb3 {row['sb3']['gflops']:.1f}"
              f" (matmul peak {peak:.0f})", flush=True)
    return rows


class Sb3Loop:
    """SB3 TD3+HER ``learn``, one gradient step per env step, run in chunks of env steps."""

    def __init__(self, hidden: tuple[int, int], warmup: int) -> None:
        self.model = sb3_model(hidden, seed=0, learning_starts=warmup)
        self.model.learn(total_timesteps=warmup + 100)  # past learning_starts: every step trains

    def run(self, steps: int) -> tuple[int, int]:
        self.model.learn(total_timesteps=steps, reset_num_timesteps=False)
        return steps, steps


class OurLoop:
    """Our in-process loop's body (rollouts, replay, updates, weight sync), one episode per call.

    ``run_algorithm1`` minus its evaluations: the same calls in the same order.
    """

    def __init__(self, form: str, hidden: tuple[int, int]) -> None:
        from mtasp.learning.loop import _Actors
        from mtasp.tasks.catalog import make_task

        sets = [f"network.hidden_sizes=[{hidden[0]},{hidden[1]}]", f"td3.batch_size={BATCH}",
                "torch_threads=1", "curriculum.student_steps=50"]
        if form == "td3_her":  # the no-curriculum baseline: TD3 + HER "future" on random goals
            sets += ["curriculum.mode=none", "curriculum.goals_per_teacher=8",
                     f"curriculum.student_updates_per_episode={8 * 50}"]
        else:  # MT-ASP: 4 teachers, 2 goals each; each agent one update per env step of its own
            sets += ["curriculum.n_teachers=4", "curriculum.goals_per_teacher=2",
                     "curriculum.teacher_steps=5", "curriculum.teacher_updates_per_goal=5",
                     f"curriculum.student_updates_per_episode={8 * 50}"]
        self.config = load_config(MTASPConfig, None, ["task=fetch-reach", *sets])
        c = self.config.curriculum
        self.task = make_task("fetch-reach")
        self.learner = MTASPLearner(self.task.spec, self.config, success_fn=self.task.is_success)
        self.actors = _Actors(self.learner, [make_task("fetch-reach") for _ in range(c.n_teachers
                                                                                    * c.goals_per_teacher)])
        self.rng, self.episode = np.random.default_rng(0), 0
        while len(self.learner.agents["student"].buffer) < BATCH:  # warm-up: the student starts updating
            self.run()

    def run(self) -> tuple[int, int]:
        from mtasp.learning.loop import _play_episode

        before = self._totals()
        student_before = self.learner.counters["student_env_steps"]
        _play_episode(self.task, self.actors, self.config, self.episode, self.rng, [])
        # One student update per student env step taken (attempts end early on success, so
        # the step count varies); the teachers' count is fixed at one per teacher step.
        taken = self.learner.counters["student_env_steps"] - student_before
        curriculum = dataclasses.replace(self.config.curriculum, student_updates_per_episode=taken)
        self.learner.config = dataclasses.replace(self.config, curriculum=curriculum)
        self.learner.update()
        self.actors.sync()
        self.episode += 1
        after = self._totals()
        return after[0] - before[0], after[1] - before[1]

    def _totals(self) -> tuple[int, int]:
        counters = self.learner.counters
        steps = sum(counters[f"{role}_env_steps"] for role in ("teacher", "student", "intern"))
        return steps, sum(v for k, v in counters.items() if k.endswith("_updates"))


def loop_rates(steps: int) -> list[dict]:
    """Env steps/s of the whole loops; chunks of ours and SB3's alternate, so the load hits both."""
    rows, hidden = [], SIZES[0]
    sb3 = Sb3Loop(hidden, warmup=1000)
    for form in ("td3_her", "mtasp"):
        ours = OurLoop(form, hidden)
        totals = {"ours": [0, 0, 0.0], "sb3": [0, 0, 0.0]}  # env steps, updates, wall
        while totals["ours"][0] < steps:
            for name, run in (("ours", ours.run), ("sb3", lambda: sb3.run(400))):
                start = time.perf_counter()
                env_steps, updates = run()
                totals[name][2] += time.perf_counter() - start
                totals[name][0] += env_steps
                totals[name][1] += updates
        row = {"form": form, "hidden": list(hidden)}
        for name, (env_steps, updates, wall) in totals.items():
            row[name] = {"env_steps": env_steps, "wall_s": round(wall, 2),
                         "env_steps_per_s": round(env_steps / wall, 1),
                         "updates_per_env_step": round(updates / env_steps, 2)}
        row["ratio"] = round(row["ours"]["env_steps_per_s"] / row["sb3"]["env_steps_per_s"], 2)
        rows.append(row)
        print(f"  loop {form:8s}: ours {row['ours']['env_steps_per_s']:6.1f} env steps/s "
              f"({row['ours']['updates_per_env_step']} updates/step)  "
              f"sb3 {row['sb3']['env_steps_per_s']:6.1f}"
              f" = {row['ratio']:.2f}x", flush=True)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="write the figures to this file")
    parser.add_argument("--seconds", type=float, default=6.0, help="timing per update case and side")
    parser.add_argument("--loop-steps", type=int, default=3000, help="timed env steps of each training loop")
    parser.add_argument("--skip-loop", action="store_true", help="only the update figures")
    args = parser.parse_args()
    torch.set_num_threads(1)
    # Process-wide, so SB3 runs under the same allocator thresholds as ours (our learners set them anyway).
    thresholds = keep_freed_memory()
    peak = matmul_gflops()
    print(f"single-thread matmul (256^3, float32): {peak:.1f} GFLOP/s", flush=True)
    updates = update_rates(args.seconds, peak)
    loops = [] if args.skip_loop else loop_rates(args.loop_steps)
    if args.json:
        import stable_baselines3

        meta = {"machine": platform.processor() or platform.machine(), "torch": torch.__version__,
                "stable_baselines3": stable_baselines3.__version__, "threads": 1,
                "allocator_thresholds": thresholds}
        document = {"meta": meta, "updates": updates, "loops": loops}
        write_json(args.json, document)
    return 0


if __name__ == "__main__":
    sys.exit(main())
