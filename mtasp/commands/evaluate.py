"""``mtasp eval RUN_DIR``: the success rate on random goals of a finished run's saved weights.

It loads ``RUN_DIR/config.yaml`` and ``RUN_DIR/checkpoint/`` and plays evaluation turns
in-process (no exploration noise): by default the same start states and goals as the
run's own evaluations, so the number matches its last ``eval.csv`` row; ``--seed`` draws
a fresh set.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from mtasp.config.base import from_dict, read_file
from mtasp.config.run import RunConfig
from mtasp.errors import UserError
from mtasp.run.core import CHECKPOINT_DIR


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", type=Path, help="a run folder written by mtasp train")
    parser.add_argument("--agent", choices=["student", "intern"], default="student", help="who to evaluate")
    parser.add_argument("--episodes", type=int, help="evaluation turns (default: the run's eval_episodes)")
    parser.add_argument("--seed", type=int, help="draw fresh random goals from this seed")
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the result as JSON")


def run(args: argparse.Namespace) -> int:
    from mtasp.learning.learner import MTASPLearner
    from mtasp.learning.loop import evaluate
    from mtasp.learning.policy import Policy
    from mtasp.tasks.catalog import make_task
    from mtasp.trial.plan import evaluation_seeds

    config = load_finished_run(args.run_dir)
    episodes = args.episodes or config.curriculum.eval_episodes
    if episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {episodes}")
    task = make_task(config.task)
    learner = MTASPLearner(task.spec, config.algorithm(), success_fn=task.is_success)
    if args.agent not in learner.agents:
        raise UserError(f"{args.run_dir} has no {args.agent} (curriculum.train_intern is off)")
    learner.load(args.run_dir / CHECKPOINT_DIR)
    policy = Policy(task.spec, args.agent, config.network)
    policy.load_bytes(learner.policy_bytes(args.agent))
    if args.seed is None:
        seeds = evaluation_seeds(config.algorithm())
        if episodes > len(seeds):
            seeds = np.concatenate([seeds, np.random.default_rng(config.seed).integers(2**31, size=episodes)])
    else:
        seeds = np.random.default_rng(args.seed).integers(2**31, size=episodes)
    rate = evaluate(task, policy, episodes, config.curriculum.student_steps, seeds)
    result = {"run_dir": str(args.run_dir), "agent": args.agent, "policy_version": policy.version,
              "episodes": episodes, "success_rate": rate}
    print(f"{args.agent} success rate on {episodes} random goals: {rate:.3f} "
          f"(policy version {policy.version})")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    task.close()
    return 0


def load_finished_run(run_dir: Path) -> RunConfig:
    """The config of a run folder that has saved weights; a clear error otherwise."""
    if not (run_dir / "config.yaml").is_file():
        raise UserError(f"{run_dir} is not a run folder (no config.yaml)")
    if not (run_dir / CHECKPOINT_DIR / "learner.json").is_file():
        raise UserError(f"{run_dir} has no saved weights ({CHECKPOINT_DIR}/): did the run finish?")
    return from_dict(RunConfig, read_file(run_dir / "config.yaml"))
