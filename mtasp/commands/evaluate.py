"""``mtasp eval``: the success rate on random goals of a run's saved weights, or of a scripted driver.

``mtasp eval RUN_DIR`` loads ``RUN_DIR/config.yaml`` and ``RUN_DIR/checkpoint/`` and plays
evaluation turns in-process (no exploration noise): by default the same start states and goals
as the run's own evaluations (its ``curriculum.eval_seed`` set, or its seed's), so the number
matches its last ``eval.csv`` row (more ``--episodes`` extend that set from the same stream);
``--seed`` draws the set a run with that seed (and no ``eval_seed``) would use, ``--eval-seed``
the set of runs with that ``curriculum.eval_seed`` (a grid's shared goals).

``mtasp eval --scripted oracle|random --task driving-block`` scores a task's bounds instead (the
task's scripted oracle, :mod:`mtasp.tasks.oracle`, and a random policy) on the same evaluation
turns, with the task preset's ``student_steps``: the oracle and random rows of a table.

``--video FILE.gif`` (driving tasks) also draws the first ``--video-goals`` turns: the car,
its goal, and (for a run) the goals its teachers would set from the same start state.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

from mtasp.config.base import from_dict, read_file
from mtasp.config.run import RunConfig
from mtasp.errors import UserError
from mtasp.run.core import CHECKPOINT_DIR
from mtasp.tasks.catalog import DRIVING_TASKS

if TYPE_CHECKING:
    import numpy as np

    from mtasp.learning.policy import Actor
    from mtasp.tasks.base import GoalTask

SCRIPTED_TASKS = (*DRIVING_TASKS, "fetch-reach")  # the tasks with a preset and a scripted oracle


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", type=Path, nargs="?", help="a run folder written by mtasp train")
    parser.add_argument("--agent", choices=["student", "intern"], default="student", help="who to evaluate")
    parser.add_argument("--scripted", choices=["oracle", "random"],
                        help="score a scripted driver instead of a run (needs --task)")
    parser.add_argument("--task", choices=SCRIPTED_TASKS, help="the task of --scripted")
    parser.add_argument("--episodes", type=int, help="evaluation turns (default: the run's eval_episodes)")
    parser.add_argument("--seed", type=int, help="draw fresh random goals from this seed")
    parser.add_argument("--eval-seed", type=int, help="the goals of runs with this curriculum.eval_seed")
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the result as JSON")
    parser.add_argument("--video", type=Path, metavar="FILE.gif", help="also draw the first turns as a GIF")
    parser.add_argument("--video-goals", type=int, default=3, help="turns in the --video GIF (default 3)")


def run(args: argparse.Namespace) -> int:
    from mtasp.learning.loop import evaluate, task_options
    from mtasp.tasks.catalog import make_task

    config, driver_name = _config(args)
    episodes = args.episodes or config.curriculum.eval_episodes
    if episodes < 1:
        raise UserError(f"--episodes must be >= 1, got {episodes}")
    if args.video is not None and (config.task not in DRIVING_TASKS or args.video.suffix.lower() != ".gif"):
        raise UserError(f"--video: GIFs of driving tasks only (FILE.gif), not {config.task} / {args.video}")
    task = make_task(config.task, **task_options(config))
    driver, teachers = _driver(args, config, task)
    seeds = evaluation_turn_seeds(args, config, episodes)
    rate = evaluate(task, driver, episodes, config.curriculum.student_steps, seeds)
    result = {"run_dir": None if args.run_dir is None else str(args.run_dir), "task": config.task,
              "agent": driver_name, "policy_version": driver.version, "episodes": episodes,
              "student_steps": config.curriculum.student_steps, "success_rate": rate}
    print(f"{driver_name} success rate on {episodes} random goals of {config.task} in "
          f"{config.curriculum.student_steps} steps: {rate:.3f} (policy version {driver.version})")
    if args.video is not None:
        _video(args, config, task, driver, driver_name, teachers, seeds)
        result["video"] = str(args.video)
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    task.close()
    return 0


def evaluation_turn_seeds(args: argparse.Namespace, config: RunConfig, episodes: int) -> np.ndarray:
    """The run's own evaluation set (extended from the same stream for more episodes), the set
    of a run seeded with ``--seed``, or the shared set of ``--eval-seed``."""
    from mtasp.config.algorithm import CurriculumConfig
    from mtasp.trial.plan import evaluation_seed_set

    if args.seed is not None and args.eval_seed is not None:
        raise UserError("give --seed or --eval-seed, not both")
    if args.eval_seed is not None:
        problem = CurriculumConfig.RANGES["eval_seed"].problem(args.eval_seed)  # the config's own bound
        if problem:
            raise UserError(f"--eval-seed {problem}")
        return evaluation_seed_set(config.seed, episodes, args.eval_seed)
    if args.seed is not None:
        return evaluation_seed_set(args.seed, episodes)
    return evaluation_seed_set(config.seed, episodes, config.curriculum.eval_seed)


def _config(args: argparse.Namespace) -> tuple[RunConfig, str]:
    """The run's config (or the task preset's, for a scripted driver) and who drives."""
    from mtasp.config.run import load_run_config

    if args.scripted is None:
        if args.run_dir is None or args.task is not None:
            raise UserError("give a RUN_DIR, or --scripted oracle|random with --task (not both)")
        return load_finished_run(args.run_dir), args.agent
    if args.run_dir is not None or args.task is None:
        raise UserError(f"--scripted {args.scripted} needs --task {'|'.join(SCRIPTED_TASKS)} and no RUN_DIR")
    return load_run_config(args.task), args.scripted


def _driver(args: argparse.Namespace, config: RunConfig,
            task: GoalTask) -> tuple[Actor, list[Actor]]:
    """The driver (Policy-shaped) and, for a run with teachers, its teachers' policies."""
    if args.scripted == "oracle":
        from mtasp.tasks.oracle import make_oracle

        return make_oracle(task), []
    if args.scripted == "random":
        from mtasp.learning.policy import RandomPolicy
        from mtasp.seeding import generator

        seed = config.seed if args.seed is None else args.seed
        return RandomPolicy(task.spec, generator(seed, "actions")), []
    from mtasp.learning.learner import MTASPLearner
    from mtasp.learning.policy import Policy
    from mtasp.roles import teacher_name

    learner = MTASPLearner(task.spec, config.algorithm(), success_fn=task.is_success)
    if args.agent not in learner.agents:
        raise UserError(f"{args.run_dir} has no {args.agent} (curriculum.train_intern is off)")
    learner.load(args.run_dir / CHECKPOINT_DIR)

    def policy(name: str, role: str) -> Policy:
        loaded = Policy(task.spec, role, config.network)
        loaded.load_bytes(learner.policy_bytes(name))
        return loaded

    names = [teacher_name(k) for k in range(config.curriculum.n_teachers)]
    teachers: list[Actor] = [policy(name, "teacher") for name in names if name in learner.agents]
    return policy(args.agent, args.agent), teachers


def _video(args: argparse.Namespace, config: RunConfig, task: GoalTask, driver: Actor, name: str,
           teachers: list[Actor], seeds: np.ndarray) -> None:
    from mtasp.tasks.driving.task import DrivingTask
    from mtasp.tasks.driving.video import record_turn, write_gif

    if not isinstance(task, DrivingTask):
        raise UserError(f"--video: GIFs of driving tasks only, not {config.task}")
    if args.video_goals < 1:
        raise UserError(f"--video-goals must be >= 1, got {args.video_goals}")
    who = {"oracle": "scripted oracle (A* + pure pursuit)", "random": "random policy"}.get(
        name, f"trained {name}")
    frames = []
    for i, seed in enumerate(seeds[:args.video_goals]):
        label = f"{config.task.removeprefix('driving-')}, {who}\ngoal {i + 1}"
        clip = record_turn(task, driver, int(seed), config.curriculum.student_steps, label, teachers=teachers,
                           teacher_steps=config.curriculum.teacher_steps)
        frames += clip.frames
    write_gif(frames, args.video)
    print(f"wrote {args.video} ({len(frames)} frames)")


def load_finished_run(run_dir: Path) -> RunConfig:
    """The config of a run folder that has saved weights; a clear error otherwise."""
    if not (run_dir / "config.yaml").is_file():
        raise UserError(f"{run_dir} is not a run folder (no config.yaml)")
    if not (run_dir / CHECKPOINT_DIR / "learner.json").is_file():
        raise UserError(f"{run_dir} has no saved weights ({CHECKPOINT_DIR}/): did the run finish?")
    return from_dict(RunConfig, read_file(run_dir / "config.yaml"))
