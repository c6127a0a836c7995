"""Algorithm 1 (MT-ASP) in one process, and its baselines, on any registered goal task.

The actor side is :func:`collect_rollout`: it drives the same :class:`~mtasp.trial.turn.TurnMachine`
as the Cogment environment service, with in-process :class:`~mtasp.learning.policy.Policy`
objects, and returns the :class:`~mtasp.trial.rollout.Rollout` the learner consumes. The loop is
:func:`run_algorithm1`:

.. code-block:: text

    for episode in 1..E:
        for i in 0..N*m-1:  teacher k = i // m sets a goal from a fresh s0;
                            if valid, the student (and intern) attempt it from s0
        learner.update()    # the same student update count whatever N
        every k episodes:   success rate on random goals = successes / evaluation episodes

Baselines (:func:`baseline_config`): ``single_teacher`` (ASP: N = 1, m = N*m) and
``no_curriculum`` (the student attempts random goals; no teacher plays). Each keeps the
number of goals per episode, so curves compare at equal budgets. A config with
``offline.goals`` (an offline intern, :mod:`mtasp.intern.offline`) trains on a recorded goal
dataset instead: episode ``e`` attempts the valid goals of the ``e``-th recorded episode.

Given a run folder, the loop writes what ``mtasp train`` writes (:mod:`mtasp.run.local`), and
can resume a killed run from its checkpoint. Every evaluation row carries the budget axes
(:func:`mtasp.run.metrics.budget_axes`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np

from mtasp.config.algorithm import CurriculumConfig, MTASPConfig, simulation_options
from mtasp.learning.learner import MTASPLearner
from mtasp.learning.policy import Actor, Policy
from mtasp.learning.rollouts import (
    Lane,
    StackedPolicies,
    TurnPlayer,
    play_lockstep,
    to_rollout,
    training_turn,
)
from mtasp.roles import learners as learner_roles
from mtasp.roles import teacher_name
from mtasp.run.goal_dataset import GoalRecord
from mtasp.run.local import LocalRunFolder, LoopState
from mtasp.run.metrics import budget_axes
from mtasp.seeding import derive_seed, generator
from mtasp.tasks.base import GoalTask, StartState
from mtasp.trial.plan import evaluation_seeds
from mtasp.trial.rollout import Phase, Rollout
from mtasp.trial.turn import Role, TurnConfig, TurnOutcome

BASELINES = ("mtasp", "single_teacher", "no_curriculum")
ConfigT = TypeVar("ConfigT", bound=MTASPConfig)  # an MTASPConfig or a RunConfig: a baseline keeps the type


# --------------------------------------------------------------------------- actor side


def run_turn(task: GoalTask, turn: TurnConfig, policies: Mapping[str, Actor], explore_sigma: float,
             rng: np.random.Generator) -> tuple[TurnOutcome, dict[Role, Phase]]:
    """Play one turn with ``policies`` (role -> Policy); the outcome and each role's phase."""
    player = TurnPlayer(task, turn)
    while not player.done:
        policy = policies[player.role]
        player.advance(policy.act(player.tick.observation, explore_sigma, rng), policy.version)
    return player.outcome, player.phases


def collect_rollout(task: GoalTask, teacher_policy: Policy | None, student_policy: Policy,
                    curriculum: CurriculumConfig, *, seed: int, rng: np.random.Generator,
                    explore_sigma: float, intern_policy: Policy | None = None,
                    teacher_index: int = 0, episode: int = 0,
                    given: tuple[StartState, np.ndarray] | None = None) -> Rollout:
    """One training turn. Without a teacher, the student attempts a random goal (no curriculum),
    or the ``given`` (s0, goal) of a recorded one."""
    policies = {"student": student_policy}
    learners: tuple[Role, ...] = learner_roles(with_intern=intern_policy is not None)
    if intern_policy is not None:
        policies["intern"] = intern_policy
    if teacher_policy is not None:
        policies["teacher"] = teacher_policy
    turn, teacher_index = training_turn(task, teacher_policy is not None, learners, curriculum, seed,
                                        teacher_index, given)
    outcome, phases = run_turn(task, turn, policies, explore_sigma, rng)
    return to_rollout(outcome, phases, teacher_index, episode)


def evaluate(task: GoalTask, policy: Actor, episodes: int, steps: int, seeds: np.ndarray,
             lanes: list[GoalTask] | None = None) -> float:
    """Success rate of ``policy`` (no exploration) on random goals: successes / ``episodes``.

    With ``lanes`` (simulators) and a batching ``Policy``, the episodes are played in
    lockstep, ``len(lanes)`` at a time.
    """
    role = "student"
    turns = [TurnConfig("eval", int(seed), teacher_steps=1, student_steps=steps) for seed in seeds[:episodes]]
    if lanes and isinstance(policy, Policy):
        outcomes = []
        for first in range(0, len(turns), len(lanes)):
            batch = [Lane(TurnPlayer(lane, turn), generator(turn.seed, "actions"), -1, None)
                     for lane, turn in zip(lanes, turns[first:first + len(lanes)], strict=False)]
            play_lockstep(batch, {role: policy}, None, [], 0.0)
            outcomes += [lane.player.outcome for lane in batch]
    else:
        outcomes = [run_turn(task, turn, {role: policy}, 0.0, generator(turn.seed, "actions"))[0]
                    for turn in turns]
    return sum(int(outcome.success.get(role, False)) for outcome in outcomes) / episodes


# --------------------------------------------------------------------------- the loop


def baseline_config(config: ConfigT, baseline: str) -> ConfigT:
    """``config`` turned into one of :data:`BASELINES`, keeping N * m goals per episode."""
    c = config.curriculum
    if baseline == "mtasp":
        return config
    if baseline == "single_teacher":
        curriculum = dataclasses.replace(c, mode="teachers", n_teachers=1,
                                         goals_per_teacher=c.n_teachers * c.goals_per_teacher)
    elif baseline == "no_curriculum":
        curriculum = dataclasses.replace(c, mode="none", n_teachers=1,
                                         goals_per_teacher=c.n_teachers * c.goals_per_teacher,
                                         train_intern=False)
    else:
        raise ValueError(f"unknown baseline '{baseline}'; expected one of {', '.join(BASELINES)}")
    return dataclasses.replace(config, curriculum=curriculum)


@dataclass
class RunResult:
    """What :func:`run_algorithm1` measured: one row per evaluation, and the trained learner."""

    config: MTASPConfig
    rows: list[dict[str, float]]
    learner: MTASPLearner


class _Actors:
    """The in-process actors: one Policy per agent, refreshed from the learner's bytes.

    ``lane_tasks``, one simulator per rollout of an episode, are set for lockstep rollouts.
    """

    def __init__(self, learner: MTASPLearner, lane_tasks: list[GoalTask] | None = None) -> None:
        self.learner = learner
        self.lane_tasks = lane_tasks or []
        self.policies = {name: Policy(learner.spec, agent.role, learner.config.network)
                         for name, agent in learner.agents.items()}
        self.sync()

    def close(self) -> None:
        """Close the lockstep simulators (the run's own task is its caller's)."""
        for task in self.lane_tasks:
            task.close()

    def sync(self) -> None:
        for name, policy in self.policies.items():
            if policy.version != self.learner.agents[name].version or policy.version == 0:
                policy.load_bytes(self.learner.policy_bytes(name))


def _play_episode(task: GoalTask, actors: _Actors, config: MTASPConfig, episode: int,
                  rng: np.random.Generator, goals: list[np.ndarray],
                  recorded_goals: list[list[GoalRecord]] | None = None) -> list[Rollout]:
    """The episode's rollouts, observed by the learner; ``recorded_goals``: an offline run's episodes.

    One after another, or in lockstep (:func:`_play_lockstep`) when the actors have a
    simulator per rollout. Either way rollout i's seed is the distributed plan's
    (``mtasp.trial.plan``: both paths play the same start states) and its exploration noise
    its own ``in-process-play`` stream (episode, i), so it does not depend on the others.
    ``rng`` (the run's ``in-process-play`` generator, saved with a checkpoint) is not drawn from.
    """
    c, p = config.curriculum, actors.policies
    recorded = recorded_goals[episode] if recorded_goals is not None else None
    count = len(recorded) if recorded is not None else c.n_teachers * c.goals_per_teacher
    stream = "offline-trials" if recorded is not None else "train-trials"
    seeds = [derive_seed(config.seed, stream, episode, i) for i in range(count)]
    noises = [generator(config.seed, "in-process-play", episode, i) for i in range(count)]
    turns: list[tuple[StartState, np.ndarray] | None] = (
        [(r.start_state, r.goal) for r in recorded] if recorded is not None else [None] * count)
    if actors.lane_tasks and len(actors.lane_tasks) >= count:
        rollouts = _play_lockstep(actors, config, episode, seeds, turns, noises)
    else:
        rollouts = []
        for i, (seed, turn, noise) in enumerate(zip(seeds, turns, noises, strict=True)):
            k = i // c.goals_per_teacher
            teacher = p[teacher_name(k)] if c.mode == "teachers" else None
            rollouts.append(collect_rollout(task, teacher, p["student"], c, seed=seed, rng=noise,
                                            explore_sigma=config.td3.exploration_sigma,
                                            intern_policy=p.get("intern"), teacher_index=k, episode=episode,
                                            given=turn))
    for rollout in rollouts:
        actors.learner.observe(rollout)
        if rollout.goal_valid:
            goals.append(rollout.goal)
    return rollouts


def _play_lockstep(actors: _Actors, config: MTASPConfig, episode: int, seeds: list[int],
                   turns: list[tuple[StartState, np.ndarray] | None],
                   noises: list[np.random.Generator]) -> list[Rollout]:
    """The episode's rollouts stepped together, each on its own simulator (``mtasp.learning.rollouts``)."""
    c, p = config.curriculum, actors.policies
    learners: tuple[Role, ...] = learner_roles(with_intern="intern" in p)
    with_teacher = c.mode == "teachers"
    lanes = []
    for i, (seed, task, given, noise) in enumerate(zip(seeds, actors.lane_tasks, turns, noises,
                                                       strict=False)):
        k = i // c.goals_per_teacher
        turn, index = training_turn(task, with_teacher, learners, c, seed, k, given)
        lanes.append(Lane(TurnPlayer(task, turn), noise, index, teacher_name(k) if with_teacher else None))
    names = [teacher_name(k) for k in range(c.n_teachers)] if with_teacher else []
    teachers = StackedPolicies([p[name] for name in names]) if names else None
    play_lockstep(lanes, p, teachers, names, config.td3.exploration_sigma)
    return [to_rollout(lane.player.outcome, lane.player.phases, lane.teacher_index, episode)
            for lane in lanes]


def _evaluation_row(task: GoalTask, actors: _Actors, config: MTASPConfig, episode: int, start: float,
                    goals: list[np.ndarray], eval_seeds: np.ndarray, last: dict[str, float]) -> dict:
    c, counters = config.curriculum, actors.learner.counters
    row = {"episode": episode, **budget_axes(counters), "wall_s": time.perf_counter() - start,
           "success_rate": evaluate(task, actors.policies["student"], c.eval_episodes, c.student_steps,
                                    eval_seeds, actors.lane_tasks),
           "goal_coverage": task.coverage_grid.coverage(np.asarray(goals)) if goals else 0.0,
           "invalid_goal_fraction": counters["goals_invalid"] / max(counters["rollouts"], 1),
           "train_success_rate": counters["student_successes"] / max(counters["goals_valid"], 1)}
    if "intern" in actors.policies:
        row["intern_success_rate"] = evaluate(task, actors.policies["intern"], c.eval_episodes,
                                              c.student_steps, eval_seeds, actors.lane_tasks)
    row.update({k: v for k, v in last.items() if k.endswith(("critic_loss", "actor_q", "bc_loss"))})
    return row


def run_algorithm1(config: MTASPConfig, *, task: GoalTask | None = None, out_dir: str | Path | None = None,
                   log: bool = False, resume: bool = False, tensorboard: bool = True,
                   task_factory: Callable[[], GoalTask] | None = None) -> RunResult:
    """Run Algorithm 1 (or a baseline, per ``config.curriculum.mode``); evaluate every k episodes.

    With ``out_dir``, the run folder of ``mtasp train`` is written as the run goes
    (:mod:`mtasp.run.local`); with ``resume`` too, a killed run goes on from its checkpoint.
    Lockstep rollouts (``config.lockstep_rollouts``) need a simulator per rollout: built by
    ``task_factory``, or by name when no ``task`` is given; a ``task`` given alone plays its
    rollouts one after another.
    """
    task, task_factory = _tasks(config, task, task_factory)
    if task.spec.name != config.task:
        raise ValueError(f"task: the config names '{config.task}' but the task given is '{task.spec.name}'")
    # The learner takes the algorithm alone, as the trainer's does (a RunConfig also has services).
    from mtasp.config.run import RunConfig

    algorithm = config.algorithm() if isinstance(config, RunConfig) else config
    learner = MTASPLearner(task.spec, algorithm, success_fn=task.is_success)
    rng = generator(config.seed, "in-process-play")  # saved with a checkpoint; each rollout has its own
    # The same evaluation goals and start states at every evaluation (and in the distributed
    # run), so curves are comparable.
    eval_seeds = evaluation_seeds(config)
    folder = LocalRunFolder(out_dir, config, task, resume, tensorboard) if out_dir is not None else None
    state = folder.start(learner) if folder is not None else LoopState()  # a resume restores the learner
    if state.rng_state:
        rng.bit_generator.state = state.rng_state
    recorded_goals = _recorded_goals(config)
    actors = _Actors(learner, _lane_tasks(algorithm, task_factory, recorded_goals))
    rows: list[dict] = []
    goals: list[np.ndarray] = list(state.goals)
    episode = state.episode
    start = time.perf_counter() - state.wall_s
    last: dict[str, float] = state.losses
    c = config.curriculum
    try:
        for episode in range(state.episode, c.episodes + 1):
            spent = 0 < c.student_step_budget <= learner.counters["student_env_steps"]
            if episode % c.eval_every == 0 or episode == c.episodes or spent:
                rows.append(_evaluation_row(task, actors, config, episode, start, goals, eval_seeds, last))
                _report(rows[-1], folder, log)
            if episode == c.episodes or spent:
                break
            rollouts = _play_episode(task, actors, config, episode, rng, goals, recorded_goals)
            last = learner.update()
            actors.sync()
            if folder is not None:
                folder.episode_done(episode + 1, rollouts, last, learner, rng, time.perf_counter() - start)
    except BaseException:
        if folder is not None:
            folder.close()  # the last checkpoint stands; a resume goes on from it
        raise
    finally:
        actors.close()
    if folder is not None:
        folder.close(learner, episode, rng, time.perf_counter() - start)
    return RunResult(config, rows, learner)


def _tasks(config: MTASPConfig, task: GoalTask | None,
           factory: Callable[[], GoalTask] | None) -> tuple[GoalTask, Callable[[], GoalTask] | None]:
    """The run's task, and what builds the lockstep simulators (by name when no task is given)."""
    from mtasp.tasks.catalog import make_task

    if task is not None:
        settings = simulation_options(config.simulation)
        if settings:  # the given task was built without them
            raise ValueError(f"simulation settings {settings} apply to the tasks the loop builds from "
                             "config.task; pass no task, or leave them at their defaults")
        return task, factory
    options = task_options(config)
    return make_task(config.task, **options), factory or (lambda: make_task(config.task, **options))


def task_options(config: MTASPConfig) -> dict[str, str | bool]:
    """The constructor options of ``config.task`` for this run's own simulators: its
    ``simulation`` settings, and, for a map task whose learners never read the map
    (``network.map_encoder: none``), no drawing of it (a fifth of a driving step's cost)."""
    from mtasp.tasks.catalog import task_spec

    options: dict[str, str | bool] = dict(simulation_options(config.simulation))
    if config.network.map_encoder == "none" and task_spec(config.task, **options).occupancy_map is not None:
        options["maps"] = False
    return options


def _lane_tasks(config: MTASPConfig, factory: Callable[[], GoalTask] | None,
                recorded: list[list[GoalRecord]] | None) -> list[GoalTask] | None:
    """One simulator per rollout of the largest episode, for lockstep rollouts (None: one after another)."""
    if not config.lockstep_rollouts or factory is None:
        return None
    c = config.curriculum
    per_episode = c.n_teachers * c.goals_per_teacher
    lanes = max((len(goals) for goals in recorded), default=0) if recorded else per_episode
    return [factory() for _ in range(lanes)]


def _recorded_goals(config: MTASPConfig) -> list[list[GoalRecord]] | None:
    """The recorded goals an offline run trains on (``offline.goals`` of a RunConfig), or None."""
    from mtasp.config.run import RunConfig

    if not isinstance(config, RunConfig) or not config.offline.goals:
        return None
    from mtasp.intern.offline import load_recorded_goals

    return load_recorded_goals(config)


def _report(row: dict, folder: LocalRunFolder | None, log: bool) -> None:
    if log:
        print(f"episode {row['episode']:5d}  student steps {row['student_env_steps']:7d}  "
              f"success {row['success_rate']:.2f}  train success {row['train_success_rate']:.2f}  "
              f"invalid goals {row['invalid_goal_fraction']:.2f}  ({row['wall_s']:.0f} s)", flush=True)
    if folder is not None:
        folder.evaluation(row)
