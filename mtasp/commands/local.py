"""``mtasp local``: Algorithm 1 (or a baseline) in one process, without Cogment.

It takes ``mtasp train``'s config flags (``--preset``, ``--config``, ``--set``, ``--run-dir``,
``--overwrite``, ``--resume``, ``--from-goals``) and writes the same run folder
(:mod:`mtasp.run.local`), so ``mtasp plot``, ``mtasp eval`` and ``mtasp train --from-goals`` work on
it. ``--baseline`` picks a baseline at the same goals per episode. Two of them are scripted
and only evaluated on the run's evaluation goals (one ``eval.csv`` row, no training):
``random_policy`` (uniformly random actions, the floor of every results table) and ``oracle``
(the task's scripted oracle, :mod:`mtasp.tasks.oracle`: the ceiling).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from mtasp.commands.common import add_config_arguments, config_from_args, config_overrides
from mtasp.commands.train import prepare_run_dir
from mtasp.config.base import ConfigError, from_dict, read_file
from mtasp.config.run import RunConfig
from mtasp.errors import UserError
from mtasp.run import lock as run_lock
from mtasp.run.metrics import read_table

RANDOM_POLICY = "random_policy"
ORACLE = "oracle"
SCRIPTED = {RANDOM_POLICY: "a random policy", ORACLE: "the scripted oracle"}
LOCK_TIMEOUT_S = 5.0  # the run folder's lock (mtasp.run.lock): a trainer that just died lets go in this time
RANDOM_POLICY_STREAM = 0x72616E64  # "rand": the random policy's actions, a seed path of their own


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mtasp.learning.loop import BASELINES

    add_config_arguments(parser)
    parser.add_argument("--run-dir", type=Path, help="the run folder to write (required, except with "
                        "--resume, and with --from-goals: default FROM-offline)")
    parser.add_argument("--baseline", choices=[*BASELINES, *SCRIPTED], default="mtasp",
                        help="run a baseline at the same goals-per-episode budget")
    parser.add_argument("--from-goals", type=Path, metavar="RUN_DIR",
                        help="train a fresh student, with no teachers, on that run's goals.jsonl (an offline "
                             "intern, docs/interns.md); its config is the default")
    parser.add_argument("--resume", type=Path, metavar="RUN_DIR",
                        help="continue a killed local run from its checkpoint, with its own config")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing run folder")
    parser.add_argument("--quiet", action="store_true", help="no line per evaluation")


def run(args: argparse.Namespace) -> int:
    from mtasp.learning.loop import baseline_config, run_algorithm1

    if args.resume is not None:
        run_lock.check_not_running(args.resume, "--resume")
        config = resumable_config(args)
        with run_lock.holding(args.resume, LOCK_TIMEOUT_S):
            run_algorithm1(config, out_dir=args.resume, log=not args.quiet, resume=True)
        return 0
    if args.from_goals is not None:
        from mtasp.intern.offline import default_run_dir, offline_run_config

        config = offline_run_config(args.from_goals, args.preset, args.config, config_overrides(args))
        args.run_dir = args.run_dir or default_run_dir(args.from_goals)
    else:
        config = config_from_args(args)
    if args.run_dir is None:
        raise UserError("--run-dir is required (the run folder to write)")
    prepare_run_dir(args.run_dir, args.overwrite)
    with run_lock.holding(args.run_dir, LOCK_TIMEOUT_S):
        if args.baseline in SCRIPTED:
            rate = run_scripted_policy(baseline_config(config, "no_curriculum"), args.run_dir, args.baseline)
            print(f"mtasp local: {SCRIPTED[args.baseline]} reaches {rate:.3f} of the evaluation goals",
                  file=sys.stderr)
            return 0
        run_algorithm1(baseline_config(config, args.baseline), out_dir=args.run_dir, log=not args.quiet)
    return 0


def resumable_config(args: argparse.Namespace) -> RunConfig:
    """The config of the killed local run ``args.resume``; an error if flags conflict or it finished."""
    given = [flag for flag, value in (("--preset", args.preset), ("--config", args.config),
                                      ("--set", args.overrides), ("--run-dir", args.run_dir),
                                      ("--from-goals", args.from_goals), ("--overwrite", args.overwrite))
             if value]
    if args.baseline != "mtasp":
        given.append("--baseline")
    if args.seed is not None:
        given.append("--seed")
    if given:
        raise UserError(f"--resume continues a run with its own config.yaml; drop {', '.join(given)}")
    path = args.resume / "config.yaml"
    if not path.is_file():
        raise UserError(f"{path} is missing: {args.resume} is not a run folder")
    try:
        config = from_dict(RunConfig, read_file(path))
    except ConfigError as error:
        raise UserError(f"{path}: {error}") from None
    episodes = config.curriculum.episodes
    if any(int(float(row["episode"])) >= episodes for row in read_table(args.resume, "eval")):
        raise UserError(f"{args.resume} has finished ({episodes} episodes and the final evaluation): "
                        "nothing to resume")
    return config


def run_scripted_policy(config: RunConfig, run_dir: Path, which: str = RANDOM_POLICY) -> float:
    """Evaluate a scripted policy (``random_policy`` or ``oracle``) on ``config``'s evaluation goals;
    one eval.csv row in ``run_dir``."""
    from mtasp.learning.learner import MTASPLearner
    from mtasp.learning.loop import evaluate, task_options
    from mtasp.learning.policy import Actor, RandomPolicy
    from mtasp.run.local import LocalRunFolder
    from mtasp.run.metrics import budget_axes
    from mtasp.run.plots import plot_run
    from mtasp.tasks.catalog import make_task
    from mtasp.tasks.oracle import make_oracle
    from mtasp.trial.plan import evaluation_seeds

    task = make_task(config.task, **task_options(config))
    c = config.curriculum
    folder = LocalRunFolder(run_dir, config, task)
    folder.start(MTASPLearner(task.spec, config, success_fn=task.is_success))
    started = time.perf_counter()
    try:
        seeds = evaluation_seeds(config)
        # the random policy's own stream: the config's seed, apart from the evaluation goals' namespace
        actions = np.random.default_rng([RANDOM_POLICY_STREAM, config.seed])
        policy: Actor = make_oracle(task) if which == ORACLE else RandomPolicy(task.spec, actions)
        rate = evaluate(task, policy, c.eval_episodes, c.student_steps, seeds)
        folder.evaluation({"episode": 0, **budget_axes({}), "wall_s": time.perf_counter() - started,
                           "success_rate": rate})
    finally:
        folder.close()
        task.close()
    plot_run(run_dir)
    return rate
