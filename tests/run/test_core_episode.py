"""TrainerCore finishes an episode even when the trial session that completed it is cancelled.

The last trial of an episode runs the episode's updates inside its datalog session, which the
orchestrator cancels about 10 s after the trial ends; driving episodes' updates take longer
on a loaded machine. Before the fix the cancellation aborted them and the run waited for ever.
"""

from __future__ import annotations

import asyncio
import threading

import numpy as np

from mtasp.config.run import load_run_config
from mtasp.learning.loop import run_turn
from mtasp.learning.policy import Policy
from mtasp.learning.rewards import RewardTable
from mtasp.run.core import TrainerCore
from mtasp.tasks.catalog import make_task
from mtasp.trial.record import TrialRecord
from mtasp.trial.rollout import Rollout
from mtasp.trial.turn import TurnConfig

SETTINGS = ["curriculum.n_teachers=1", "curriculum.goals_per_teacher=1", "curriculum.episodes=2",
            "curriculum.eval_episodes=1",
            "curriculum.teacher_steps=3", "curriculum.student_steps=3", "td3.batch_size=2"]


def record(task, config, mode: str) -> TrialRecord:
    """A real turn of ``mode`` (train or eval) with untrained policies, as the trainer receives it."""
    c = config.curriculum
    turn = TurnConfig(mode, 5, teacher_steps=c.teacher_steps, student_steps=c.student_steps,
                      rewards=RewardTable.from_config(c, task.spec))
    policies = {role: Policy(task.spec, role, config.network) for role in ("teacher", "student")}
    outcome, phases = run_turn(task, turn, policies, 0.0, np.random.default_rng(0))
    rollout = Rollout(episode=0, teacher_index=0 if mode == "train" else -1, start_state=outcome.start_state,
                      goal=outcome.goal, goal_valid=outcome.goal_valid, teacher=phases.get("teacher"),
                      student=phases.get("student"), student_success=outcome.success.get("student", False))
    return TrialRecord(trial_id=f"{mode}-0", mode=mode, episode=0, trial_index=0, episode_trials=1,
                       agent="student", samples=10, outcome=outcome, rollout=rollout)


def test_an_episode_is_published_though_the_session_that_completed_it_was_cancelled(tmp_path):
    config = load_run_config("fetch-reach-quick", None, SETTINGS)
    task = make_task(config.task)
    announced: list[int] = []

    async def publish(weights, announcement) -> None:
        announced.append(announcement.episode)

    async def scenario() -> None:
        core = TrainerCore(config, tmp_path, publish, task=task, tensorboard=False)
        await core.start()
        await core.record(record(task, config, "eval"))  # episode 1 is published after episode 0's evaluation
        learning, release = threading.Event(), threading.Event()
        learn = core._learn

        def slow_learn(rollouts):
            learning.set()
            release.wait(30)
            return learn(rollouts)

        core._learn = slow_learn
        session = asyncio.ensure_future(core.record(record(task, config, "train")))
        assert await asyncio.to_thread(learning.wait, 30)
        session.cancel()  # the orchestrator gives up on the trial's datalog stream
        release.set()
        for _ in range(300):  # bounded poll for the publication of episode 1
            if 1 in announced:
                break
            await asyncio.sleep(0.1)
        await core.close()

    asyncio.run(scenario())
    task.close()
    assert announced == [0, 1]
