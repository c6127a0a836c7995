"""The trainer core with a fake publisher and a toy task: no processes, no Cogment."""

from __future__ import annotations

import asyncio
import threading
from pathlib import Path

import numpy as np

from mtasp.config.run import load_run_config
from mtasp.learning.loop import run_turn
from mtasp.learning.rewards import RewardTable
from mtasp.run.core import TrainerCore
from mtasp.sdk.model_sync import Announcement
from mtasp.tasks.base import StartState
from mtasp.trial.plan import evaluation_trials, training_trials
from mtasp.trial.record import TrialRecord
from mtasp.trial.rollout import Rollout
from mtasp.trial.turn import TurnConfig, TurnOutcome
from tests.learning.toy import ToyTask


class Wander:
    """A policy with a version: random actions."""

    def __init__(self, version: int) -> None:
        self.version = version

    def act(self, observation, explore_sigma, rng) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, 2).astype(np.float32)


def run_config(**sets):
    overrides = ["curriculum.n_teachers=1", "curriculum.goals_per_teacher=2", "curriculum.episodes=3",
                 "curriculum.eval_every=1", "curriculum.eval_episodes=2", "curriculum.teacher_steps=4",
                 "curriculum.student_steps=4", "td3.batch_size=4", "curriculum.student_updates_per_episode=2",
                 "curriculum.teacher_updates_per_goal=1", "curriculum.demo_batch_size=4",
                 *(f"{key}={value}" for key, value in sets.items())]
    return load_run_config("fetch-reach-quick", overrides=overrides)


def train_record(task: ToyTask, config, plan, versions: dict[str, int]) -> TrialRecord:
    """A training trial as the trainer's datalog rebuilds it, played by wandering policies."""
    c = config.curriculum
    turn = TurnConfig("train", plan.seed, c.teacher_steps, c.student_steps,
                      rewards=RewardTable.from_config(c, task.spec), teacher_index=plan.teacher_index)
    policies = {"teacher": Wander(versions[f"teacher/{plan.teacher_index}"]),
                "student": Wander(versions["student"])}
    outcome, phases = run_turn(task, turn, policies, 0.0, np.random.default_rng(plan.seed))
    rollout = Rollout(episode=plan.episode, teacher_index=plan.teacher_index, start_state=outcome.start_state,
                      goal=outcome.goal, goal_valid=outcome.goal_valid, invalid_reason=outcome.invalid_reason,
                      teacher=phases.get("teacher"), student=phases.get("student"),
                      student_success=outcome.success.get("student", False))
    return TrialRecord(plan.trial_id, "train", plan.episode, plan.index, plan.episode_trials, "student",
                       samples=10, outcome=outcome, rollout=rollout,
                       policy_versions={"teacher": policies["teacher"].version,
                                        "student": policies["student"].version})


def eval_record(plan, student_version: int, success: bool = True) -> TrialRecord:
    outcome = TurnOutcome("eval", -1, StartState("toy-point", b""), ("student",), steps={"student": 3},
                          success={"student": success})
    return TrialRecord(plan.trial_id, "eval", plan.episode, plan.index, plan.episode_trials, plan.agent,
                       samples=5, outcome=outcome, rollout=None, policy_versions={"student": student_version})


class Published(list):
    async def __call__(self, weights, announcement: Announcement) -> None:
        self.append(announcement)


class Harness:
    """A trainer core on the toy task, a list for its announcements, and trials to feed it."""

    def __init__(self, run_dir: Path, tensorboard: bool = False) -> None:
        self.config, self.task, self.published = run_config(), ToyTask(), Published()
        self.core = TrainerCore(self.config, run_dir, self.published, task=self.task, tensorboard=tensorboard)
        self.versions: dict[str, int] = {}

    async def start(self) -> None:
        await self.core.start()
        self.versions = self.published[-1].versions  # what the first trials act with

    def train_record(self, plan) -> TrialRecord:
        return train_record(self.task, self.config, plan, self.versions)

    async def train(self, plans) -> None:
        for plan in plans:
            await self.core.record(self.train_record(plan))

    async def evaluate(self, plans) -> None:
        for plan in plans:
            await self.core.record(eval_record(plan, self.versions["student"]))


def test_the_initial_weights_go_out_before_the_optimisers_are_built_and_those_follow_at_once(tmp_path: Path):
    """The first trials wait for the initial weights: their publish does not wait for the
    optimisers (the first one imports torch._dynamo, a second of start-up); the trainer builds
    them right after, while the first trials run."""
    built_at_publish = []

    class Watching(Published):
        async def __call__(self, weights, announcement: Announcement) -> None:
            built_at_publish.append([a.td3.optimizers_built for a in run.core.learner.agents.values()])
            await super().__call__(weights, announcement)

    async def main():
        await run.start()
        await run.core.warmed_up
        built = [a.td3.optimizers_built for a in run.core.learner.agents.values()]
        await run.core.close()
        return built

    run = Harness(tmp_path)
    run.published = run.core.publish = Watching()
    built = asyncio.run(asyncio.wait_for(main(), 60))
    assert built_at_publish == [[False] * len(run.core.learner.agents)]
    assert built == [True] * len(run.core.learner.agents)


def test_the_policy_lag_counts_from_the_published_weights_not_the_learners_live_versions(tmp_path: Path):
    # An evaluation trial of episode 0 ends while episode 0's update runs on the learner
    # thread: the learner's versions are already bumped, but nothing new is published yet.
    # The trial acted on the latest published weights, so its lag is 0.
    async def main():
        run = Harness(tmp_path)
        await run.start()
        updating, release = asyncio.Event(), threading.Event()
        loop, update = asyncio.get_running_loop(), run.core.learner.update

        def slow_update():
            losses = update()  # bumps the versions
            loop.call_soon_threadsafe(updating.set)
            release.wait(10)
            return losses

        run.core.learner.update = slow_update
        *first, last = training_trials(run.config, "r1", 0)
        await run.train(first)
        finishing = asyncio.create_task(run.core.record(run.train_record(last)))
        await updating.wait()
        await run.evaluate(evaluation_trials(run.config, "r1", 0)[:1])
        release.set()
        await finishing
        row = run.core.metrics.rows["metrics"][-1]
        await run.core.close()
        return row

    row = asyncio.run(asyncio.wait_for(main(), 60))
    assert row["policy_lag_max"] == 0
    assert row["policy_lag_mean"] == 0.0


def test_an_episode_is_announced_once_its_training_and_evaluation_rounds_are_in(tmp_path: Path):
    async def main():
        run = Harness(tmp_path)
        await run.start()
        await run.train(training_trials(run.config, "r1", 0))
        trained_only = [a.episode for a in run.published]
        await run.evaluate(evaluation_trials(run.config, "r1", 0))
        await run.core.close()
        return trained_only, run.published, run.core

    trained_only, published, core = asyncio.run(asyncio.wait_for(main(), 60))
    assert trained_only == [0]                     # the evaluation round of episode 0 was not in
    assert [a.episode for a in published] == [0, 1]
    assert published[-1].versions["student"] > published[0].versions["student"]
    assert "success_rate" in published[-1].summary
    assert core.episode == 1
    assert core.trial_report.evaluated == ["0/student"]


def test_the_cores_file_writes_run_off_the_event_loop(tmp_path: Path, monkeypatch):
    # The trainer is also the trials' datalog server: a goal fsync, a metrics rewrite, a
    # TensorBoard flush or the final plot on its event loop stalls every trial's samples.
    import mtasp.run.core as core_module
    import mtasp.run.goal_dataset as goal_dataset
    from mtasp.run.metrics import MetricsLog

    on_loop: list[str] = []
    loop_thread = threading.main_thread()

    def spy(name, function):
        def called(*args, **kwargs):
            if threading.current_thread() is loop_thread:
                on_loop.append(name)
            return function(*args, **kwargs)
        return called

    monkeypatch.setattr(goal_dataset.os, "fsync", spy("goal fsync", goal_dataset.os.fsync))
    monkeypatch.setattr(MetricsLog, "add", spy("metrics row", MetricsLog.add))
    monkeypatch.setattr(core_module, "plot_run", spy("plot", core_module.plot_run))

    async def main():
        run = Harness(tmp_path, tensorboard=True)
        await run.start()
        await run.train(training_trials(run.config, "r1", 0))
        await run.evaluate(evaluation_trials(run.config, "r1", 0))
        await run.core.close()

    asyncio.run(asyncio.wait_for(main(), 60))
    assert (tmp_path / "plot.png").is_file()
    assert (tmp_path / "goals.jsonl").stat().st_size > 0
    assert on_loop == []


def test_trials_recorded_at_once_are_all_counted_in_the_checkpoint(tmp_path: Path):
    # The datalog hands the core its trials concurrently; the goal dataset's appends run on the
    # I/O thread meanwhile. The checkpoint must vouch for every goal written, no more, no less.
    from mtasp.run.goal_dataset import read_goal_dataset

    async def main():
        run = Harness(tmp_path)
        await run.start()
        plans = training_trials(run.config, "r1", 0)
        await asyncio.gather(*(run.core.record(run.train_record(plan)) for plan in plans))
        state = run.core._trainer_state()
        await run.core.close()
        return state, len(plans)

    state, trials = asyncio.run(asyncio.wait_for(main(), 60))
    goals = read_goal_dataset(tmp_path)
    assert state.goal_records == len(goals) == trials
    assert state.goal_bytes == (tmp_path / "goals.jsonl").stat().st_size
