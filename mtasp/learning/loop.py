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
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import numpy as np

from mtasp.config.algorithm import CurriculumConfig, MTASPConfig
from mtasp.learning.learner import MTASPLearner, teacher_name
from mtasp.learning.maps import pack_map
from mtasp.learning.policy import Actor, Policy
from mtasp.learning.rewards import RewardTable
from mtasp.roles import learners as learner_roles
from mtasp.run.goal_dataset import GoalRecord
from mtasp.run.local import LocalRunFolder, LoopState
from mtasp.run.metrics import budget_axes
from mtasp.seeding import derive_seed, generator
from mtasp.tasks.base import GoalTask, StartState, TaskObservation
from mtasp.trial.plan import evaluation_seeds
from mtasp.trial.rollout import Phase, Rollout
from mtasp.trial.turn import Role, TurnConfig, TurnMachine, TurnOutcome

BASELINES = ("mtasp", "single_teacher", "no_curriculum")
ConfigT = TypeVar("ConfigT", bound=MTASPConfig)  # an MTASPConfig or a RunConfig: a baseline keeps the type


# --------------------------------------------------------------------------- actor side


@dataclass
class _PhaseRecorder:
    """Observations and actions of one phase, as they happen."""

    observations: list[TaskObservation] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    versions: list[int] = field(default_factory=list)

    def build(self, desired_goal: np.ndarray | None, terminated: bool, truncated: bool) -> Phase:
        obs = self.observations
        return Phase(
            vectors=np.stack([o.vector for o in obs]).astype(np.float32),
            achieved_goals=np.stack([o.achieved_goal for o in obs]).astype(np.float32),
            actions=np.stack(self.actions).astype(np.float32), maps=_packed_maps(obs),
            desired_goal=None if desired_goal is None else np.asarray(desired_goal, np.float32).copy(),
            terminated=terminated, truncated=truncated,
            policy_versions=np.asarray(self.versions, dtype=np.int64))


def _packed_maps(observations: list[TaskObservation]) -> np.ndarray | None:
    """The phase's car and obstacle channels, packed; None for a vector task."""
    maps = [o.occupancy_map for o in observations]
    if maps[0] is None:
        return None
    present = [m[:2] for m in maps if m is not None]
    if len(present) != len(maps):
        raise ValueError("a phase's observations must all carry an occupancy map, or none")
    return pack_map(np.stack(present))


def run_turn(task: GoalTask, turn: TurnConfig, policies: Mapping[str, Actor], explore_sigma: float,
             rng: np.random.Generator) -> tuple[TurnOutcome, dict[Role, Phase]]:
    """Play one turn with ``policies`` (role -> Policy); the outcome and each role's phase."""
    machine = TurnMachine(task, turn)
    tick = machine.start()
    recorders: dict[Role, _PhaseRecorder] = {}
    phases: dict[Role, Phase] = {}
    while tick.role is not None:
        role = tick.role
        if role not in recorders:  # the first tick of its phase
            recorders[role] = _PhaseRecorder([tick.observation])
        policy = policies[role]
        action = policy.act(tick.observation, explore_sigma, rng)
        recorders[role].actions.append(action)
        recorders[role].versions.append(policy.version)
        tick = machine.step(action)
        if tick.ended is not None:
            ended = tick.ended
            recorders[ended.role].observations.append(ended.observation)
            goal = None if ended.role == "teacher" else machine.outcome.goal
            phases[ended.role] = recorders[ended.role].build(goal, ended.terminated, ended.truncated)
        else:
            recorders[role].observations.append(tick.observation)
    return machine.outcome, phases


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
    steps = curriculum.teacher_steps, curriculum.student_steps
    rewards = RewardTable.from_config(curriculum, task.spec)
    if teacher_policy is not None:
        policies["teacher"] = teacher_policy
        turn = TurnConfig("train", seed, *steps, learners=learners, rewards=rewards,
                          teacher_index=teacher_index)
    else:
        # A random goal from the turn's own goal stream, as in an evaluation turn: independent of
        # s0 and of the exploration noise.
        start, goal = given if given is not None else (task.reset(seed),
                                                      task.sample_random_goal(generator(seed, "goal")))
        turn = TurnConfig("offline", seed, *steps, learners=learners, rewards=rewards,
                          given_start_state=start, given_goal=goal)
        teacher_index = -1
    outcome, phases = run_turn(task, turn, policies, explore_sigma, rng)
    return Rollout(
        episode=episode, teacher_index=teacher_index, start_state=outcome.start_state,
        goal=outcome.require_goal(),
        goal_valid=outcome.goal_valid, invalid_reason=outcome.invalid_reason,
        teacher=phases.get("teacher"), student=phases.get("student"), intern=phases.get("intern"),
        student_success=outcome.success.get("student", False),
        intern_success=outcome.success.get("intern", False))


def evaluate(task: GoalTask, policy: Actor, episodes: int, steps: int, seeds: np.ndarray) -> float:
    """Success rate of ``policy`` (no exploration) on random goals: successes / ``episodes``."""
    successes = 0
    role = "student"
    for seed in seeds[:episodes]:
        turn = TurnConfig("eval", int(seed), teacher_steps=1, student_steps=steps)
        outcome, _ = run_turn(task, turn, {role: policy}, 0.0, generator(int(seed), "actions"))
        successes += int(outcome.success.get(role, False))
    return successes / episodes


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
    """The in-process actors: one Policy per agent, refreshed from the learner's bytes."""

    def __init__(self, learner: MTASPLearner) -> None:
        self.learner = learner
        self.policies = {name: Policy(learner.spec, agent.role, learner.config.network)
                         for name, agent in learner.agents.items()}
        self.sync()

    def sync(self) -> None:
        for name, policy in self.policies.items():
            if policy.version != self.learner.agents[name].version or policy.version == 0:
                policy.load_bytes(self.learner.policy_bytes(name))


def _play_episode(task: GoalTask, actors: _Actors, config: MTASPConfig, episode: int,
                  rng: np.random.Generator, goals: list[np.ndarray],
                  recorded_goals: list[list[GoalRecord]] | None = None) -> list[Rollout]:
    """The episode's rollouts, observed by the learner; ``recorded_goals``: an offline run's episodes."""
    c, p = config.curriculum, actors.policies
    recorded = recorded_goals[episode] if recorded_goals is not None else None
    rollouts = []
    for i in range(len(recorded) if recorded is not None else c.n_teachers * c.goals_per_teacher):
        k = i // c.goals_per_teacher
        teacher = p[teacher_name(k)] if c.mode == "teachers" else None
        turn = (recorded[i].start_state, recorded[i].goal) if recorded is not None else None
        # The distributed plan's seeds (mtasp.trial.plan.training_trials / offline replay_trials):
        # both paths play the same start states.
        stream = "offline-trials" if recorded is not None else "train-trials"
        seed = derive_seed(config.seed, stream, episode, i)
        rollout = collect_rollout(task, teacher, p["student"], c, seed=seed, rng=rng,
                                  explore_sigma=config.td3.exploration_sigma, intern_policy=p.get("intern"),
                                  teacher_index=k, episode=episode, given=turn)
        actors.learner.observe(rollout)
        rollouts.append(rollout)
        if rollout.goal_valid:
            goals.append(rollout.goal)
    return rollouts


def _evaluation_row(task: GoalTask, actors: _Actors, config: MTASPConfig, episode: int, start: float,
                    goals: list[np.ndarray], eval_seeds: np.ndarray, last: dict[str, float]) -> dict:
    c, counters = config.curriculum, actors.learner.counters
    row = {"episode": episode, **budget_axes(counters), "wall_s": time.perf_counter() - start,
           "success_rate": evaluate(task, actors.policies["student"], c.eval_episodes, c.student_steps,
                                    eval_seeds),
           "goal_coverage": task.coverage_grid.coverage(np.asarray(goals)) if goals else 0.0,
           "invalid_goal_fraction": counters["goals_invalid"] / max(counters["rollouts"], 1),
           "train_success_rate": counters["student_successes"] / max(counters["goals_valid"], 1)}
    if "intern" in actors.policies:
        row["intern_success_rate"] = evaluate(task, actors.policies["intern"], c.eval_episodes,
                                              c.student_steps, eval_seeds)
    row.update({k: v for k, v in last.items() if k.endswith(("critic_loss", "actor_q", "bc_loss"))})
    return row


def run_algorithm1(config: MTASPConfig, *, task: GoalTask | None = None, out_dir: str | Path | None = None,
                   log: bool = False, resume: bool = False, tensorboard: bool = True) -> RunResult:
    """Run Algorithm 1 (or a baseline, per ``config.curriculum.mode``); evaluate every k episodes.

    With ``out_dir``, the run folder of ``mtasp train`` is written as the run goes
    (:mod:`mtasp.run.local`); with ``resume`` too, a killed run goes on from its checkpoint.
    """
    from mtasp.tasks.catalog import make_task

    task = make_task(config.task) if task is None else task
    if task.spec.name != config.task:
        raise ValueError(f"task: the config names '{config.task}' but the task given is '{task.spec.name}'")
    # The learner takes the algorithm alone, as the trainer's does (a RunConfig also has services).
    from mtasp.config.run import RunConfig

    algorithm = config.algorithm() if isinstance(config, RunConfig) else config
    learner = MTASPLearner(task.spec, algorithm, success_fn=task.is_success)
    rng = generator(config.seed, "in-process-play")  # exploration noise only
    # The same evaluation goals and start states at every evaluation (and in the distributed
    # run), so curves are comparable.
    eval_seeds = evaluation_seeds(config)
    folder = LocalRunFolder(out_dir, config, task, resume, tensorboard) if out_dir is not None else None
    state = folder.start(learner) if folder is not None else LoopState()  # a resume restores the learner
    if state.rng_state:
        rng.bit_generator.state = state.rng_state
    actors, recorded_goals = _Actors(learner), _recorded_goals(config)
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
    if folder is not None:
        folder.close(learner, episode, rng, time.perf_counter() - start)
    return RunResult(config, rows, learner)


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
