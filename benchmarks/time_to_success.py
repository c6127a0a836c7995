"""Time to a sustained 90% on random FetchReach goals: ours against Stable-Baselines3 TD3+HER.

Reported, not targeted (issue 11). Both sides learn FetchReach with hindsight relabelling
(4 ``future`` goals), 64x64 networks, batch 256, and are scored on the same 100 evaluation goals
(``curriculum.eval_seed`` 20261215, the FetchReach grids' set) by the same evaluator
(``mtasp.learning.loop.evaluate``). The budget is each side's process CPU time, evaluations
included (both are single-threaded, so this is the wall time on an idle core; CPU time is what
load from other processes does not inflate); "sustained" is the first evaluation from which
success never drops below 90% (``mtasp.experiment.stats.sustained_index``).

* **ours**: ``mtasp local`` with the configs of ``docs/results/fetchreach-her/spec.yaml``:
  TD3-HER (no curriculum, 100 updates per 16 goals) and N4-her (4 teachers), 60 episodes,
  evaluated every 10 episodes;
* **SB3**: ``TD3`` + ``HerReplayBuffer`` on gymnasium-robotics' ``FetchReach-v4`` as SB3's users
  train it (reward -1 per step short of the goal, 0 at it, 50 steps, no early termination; the
  same simulator and success radius as ours), one update per env step after 256 steps, Gaussian
  exploration 0.2, TD3's settings otherwise as ours (tau 0.05, policy delay 2, target noise
  0.2 / 0.5, discount 0.98, lr 1e-3); evaluated every ``--eval-every`` steps.

    python benchmarks/time_to_success.py --json FILE [--seeds 1 2 3] [--sb3-steps 30000]
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from common import write_json

from mtasp.experiment.stats import sustained_index
from mtasp.learning.loop import evaluate
from mtasp.tasks import make_task
from mtasp.tasks.base import TaskObservation
from mtasp.trial.plan import evaluation_seed_set

EVAL_SEED, EVAL_GOALS, HORIZON, THRESHOLD = 20261215, 100, 50, 0.9
GYM_ID = "FetchReach-v4"
BASE = ["buffer.hindsight=future", "curriculum.episodes=60", "curriculum.teacher_steps=5",
        "curriculum.eval_every=10", f"curriculum.eval_episodes={EVAL_GOALS}",
        f"curriculum.eval_seed={EVAL_SEED}", "checkpoint.every=10", "torch_threads=1"]
OURS = {"TD3-HER": ["--baseline", "no_curriculum"],
        "N4-her": ["--set", "curriculum.n_teachers=4", "--set", "curriculum.goals_per_teacher=4"]}


def to_sustained(curve: list[dict[str, float]]) -> dict[str, float | None]:
    """The row of ``curve`` (evaluations in order) where success is first sustained >= 90%."""
    index = sustained_index([row["success"] for row in curve], THRESHOLD)
    row = None if index is None else curve[index]
    return {"cpu_s": None if row is None else row["cpu_s"],
            "env_steps": None if row is None else row["env_steps"], "final_success": curve[-1]["success"]}


def ours(name: str, seed: int) -> dict:
    with tempfile.TemporaryDirectory() as folder:
        run_dir = Path(folder) / "run"
        command = [sys.executable, "-m", "mtasp", "local", "--preset", "fetch-reach", "--seed", str(seed),
                   "--run-dir", str(run_dir), "--quiet", *OURS[name]]
        for override in BASE:
            command += ["--set", override]
        subprocess.run(command, check=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
        with (run_dir / "eval.csv").open() as handle:
            curve = [{"success": float(r["success_rate"]), "cpu_s": float(r["cpu_s"]),
                      "env_steps": float(r["env_steps"])} for r in csv.DictReader(handle)]
    return {"side": "ours", "config": name, "seed": seed, "curve": curve, **to_sustained(curve)}


class SB3Driver:
    """An SB3 model as an ``Actor`` of our evaluator: its deterministic action for our observation."""

    version = 0

    def __init__(self, model) -> None:
        self.model = model

    def act(self, obs: TaskObservation, explore_sigma: float, rng: np.random.Generator) -> np.ndarray:
        goal = obs.desired_goal if obs.desired_goal is not None else obs.achieved_goal
        action, _ = self.model.predict({"observation": obs.vector, "achieved_goal": obs.achieved_goal,
                                        "desired_goal": goal}, deterministic=True)
        return np.asarray(action, dtype=np.float32)


def fetch_reach_env(seed: int):
    """gymnasium-robotics' FetchReach, as SB3's users train on it: reward -1 / 0, 50 steps, no termination."""
    import gymnasium as gym
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    env = gym.make(GYM_ID)
    env.reset(seed=seed)
    return env


def sb3(seed: int, steps: int, eval_every: int) -> dict:
    from stable_baselines3 import TD3, HerReplayBuffer
    from stable_baselines3.common.noise import NormalActionNoise

    torch.set_num_threads(1)
    started = time.process_time()
    env = fetch_reach_env(seed)
    actions = env.action_space.shape[0]
    model = TD3("MultiInputPolicy", env, learning_rate=1e-3, buffer_size=1_000_000, learning_starts=256,
                batch_size=256, tau=0.05, gamma=0.98, train_freq=1, gradient_steps=1, policy_delay=2,
                target_policy_noise=0.2, target_noise_clip=0.5,
                action_noise=NormalActionNoise(np.zeros(actions), 0.2 * np.ones(actions)),
                replay_buffer_class=HerReplayBuffer,
                replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
                policy_kwargs={"net_arch": [64, 64]}, seed=seed, device="cpu", verbose=0)
    task, driver = make_task("fetch-reach"), SB3Driver(model)
    seeds = evaluation_seed_set(0, EVAL_GOALS, EVAL_SEED)
    curve, eval_cpu = [], 0.0
    for done in range(eval_every, steps + 1, eval_every):
        model.learn(eval_every, reset_num_timesteps=False)
        before = time.process_time()
        success = evaluate(task, driver, EVAL_GOALS, HORIZON, seeds)
        eval_cpu += time.process_time() - before
        curve.append({"success": success, "cpu_s": time.process_time() - started, "env_steps": float(done),
                      "eval_cpu_s": eval_cpu})
        print(f"  sb3 seed {seed}: {done} steps, success {success:.2f}", flush=True)
    task.close()
    return {"side": "sb3", "config": "SB3 TD3+HER", "seed": seed, "curve": curve, "eval_cpu_s": eval_cpu,
            **to_sustained(curve)}


def summary(runs: list[dict]) -> dict[str, dict]:
    table: dict[str, dict] = {}
    for run in runs:
        entry = table.setdefault(run["config"], {"cpu_s": [], "env_steps": [], "final_success": []})
        for key in entry:
            entry[key].append(run[key])
    for entry in table.values():
        reached = [v for v in entry["cpu_s"] if v is not None]
        entry["seeds_reaching"] = len(reached)
        entry["median_cpu_s"] = float(np.median(reached)) if reached else None
    return table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--ours", nargs="+", default=list(OURS), choices=list(OURS))
    parser.add_argument("--sb3-steps", type=int, default=30_000, help="SB3's budget of env steps")
    parser.add_argument("--eval-every", type=int, default=2_000, help="SB3's env steps between evaluations")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args()
    runs = []
    for seed in args.seeds:  # the sides alternate seed by seed, so load falls on both
        runs += [ours(name, seed) for name in args.ours]
        runs.append(sb3(seed, args.sb3_steps, args.eval_every))
        for run in runs[-len(args.ours) - 1:]:
            print(f"{run['config']:12s} seed {seed}: sustained 90% at {run['cpu_s']} CPU s, "
                  f"{run['env_steps']} env steps; final {run['final_success']:.2f}", flush=True)
    table = summary(runs)
    for name, entry in table.items():
        print(f"{name:12s} median CPU s to sustained 90%: {entry['median_cpu_s']} "
              f"({entry['seeds_reaching']}/{len(entry['cpu_s'])} seeds reach it)")
    write_json(args.json, {"threshold": THRESHOLD, "eval_goals": EVAL_GOALS, "eval_seed": EVAL_SEED,
                           "summary": table, "runs": runs})


if __name__ == "__main__":
    main()
