"""Trial samples -> Rollout (mtasp.trial.record): the trainer rebuilds what the in-process loop records."""

from __future__ import annotations

import numpy as np
import pytest

from mtasp.learning.loop import run_turn
from mtasp.spec import pb
from mtasp.tasks.base import GoalTask
from mtasp.trial import codec
from mtasp.trial.record import RecordError, TrialRecorder
from mtasp.trial.turn import TurnConfig, TurnMachine


class ScriptedPolicy:
    """Duck-types mtasp.learning.policy.Policy: a fixed action sequence, and a version."""

    def __init__(self, role: str, version: int) -> None:
        self.role, self.version, self.calls = role, version, 0

    def act(self, observation, explore_sigma, rng) -> np.ndarray:
        self.calls += 1
        sign = 1.0 if self.role == "teacher" else -0.5
        return np.array([sign * 0.7, 0.3 * np.sin(self.calls), sign * 0.2, 0.0], dtype=np.float32)


def policies() -> dict:
    return {"teacher": ScriptedPolicy("teacher", 3), "student": ScriptedPolicy("student", 5),
            "intern": ScriptedPolicy("intern", 2)}


def trial_samples(task: GoalTask, turn: TurnConfig) -> list[tuple[pb.Observation, dict[str, pb.Action]]]:
    """What the datalog receives for one trial: per tick, the observation and every actor's action."""
    players = policies()
    roles = ["teacher", *turn.learners] if turn.mode == "train" else list(turn.learners)
    machine = TurnMachine(task, turn)
    tick, samples = machine.start(), []
    while not tick.done:
        message = codec.encode_observation(tick, task.spec)
        values = players[tick.role].act(tick.observation, 0.0, None)
        actions = {role: codec.encode_action(values, players[role].version) if role == tick.role
                   else codec.idle_action() for role in roles}
        samples.append((message, actions))
        tick = machine.step(values)
    samples.append((codec.encode_observation(tick, task.spec, machine.outcome), {}))
    return samples


def record(task: GoalTask, samples, mode: int = pb.MODE_TRAIN) -> TrialRecorder:
    recorder = TrialRecorder("t-1", task.spec, pb.TrialConfig(episode=4, mode=mode, trial_index=2,
                                                               episode_trials=8))
    for observation, actions in samples:
        recorder.add(observation, actions)
    return recorder


@pytest.mark.parametrize("learners", [("student",), ("student", "intern")])
def test_samples_rebuild_the_in_process_rollout(fetch_reach: GoalTask, learners):
    turn = TurnConfig(mode="train", seed=13, teacher_steps=6, student_steps=5, learners=learners,
                      teacher_index=1)
    result = record(fetch_reach, trial_samples(fetch_reach, turn)).finish()
    outcome, phases = run_turn(fetch_reach, turn, policies(), 0.0, np.random.default_rng(0))

    assert not result.error
    assert result.samples == 6 + 5 * len(learners) + 1
    assert (result.episode, result.trial_index, result.episode_trials, result.mode) == (4, 2, 8, "train")
    rollout = result.rollout
    assert rollout.teacher_index == 1
    assert rollout.goal_valid == outcome.goal_valid
    np.testing.assert_array_equal(rollout.goal, outcome.goal)
    for role, expected in phases.items():
        rebuilt = getattr(rollout, role)
        for name in ("vectors", "achieved_goals", "actions", "policy_versions"):
            np.testing.assert_array_equal(getattr(rebuilt, name), getattr(expected, name),
                                          err_msg=f"{role}.{name}")
        assert (rebuilt.terminated, rebuilt.truncated) == (expected.terminated, expected.truncated)
        if role == "teacher":
            assert rebuilt.desired_goal is None
        else:
            np.testing.assert_array_equal(rebuilt.desired_goal, outcome.goal)
    versions = {"teacher": 3, "student": 5, "intern": 2}
    assert result.policy_versions == {role: versions[role] for role in ("teacher", *learners)}


def test_a_lost_sample_is_an_error_naming_the_trial(fetch_reach: GoalTask):
    samples = trial_samples(fetch_reach, TurnConfig(mode="train", seed=1, teacher_steps=4, student_steps=3))
    del samples[2]
    with pytest.raises(RecordError, match=r"trial t-1: teacher step 3 after 2 actions"):
        record(fetch_reach, samples)


def test_a_trial_without_outcome_is_a_failed_trial(fetch_reach: GoalTask):
    samples = trial_samples(fetch_reach, TurnConfig(mode="eval", seed=1, teacher_steps=1, student_steps=3))
    result = record(fetch_reach, samples[:-1], pb.MODE_EVAL).finish()
    assert result.rollout is None
    assert "without an outcome" in result.error


def test_an_error_outcome_is_reported(fetch_reach: GoalTask):
    outcome = pb.TrialOutcome(complete=False, error="simulator exploded")
    final = pb.Observation(phase=pb.PHASE_DONE, outcome=outcome)
    result = record(fetch_reach, [(final, {})]).finish()
    assert result.error == "simulator exploded"
    assert result.samples == 1


def test_a_failed_record_names_itself_when_its_outcome_is_required(fetch_reach: GoalTask):
    outcome = pb.TrialOutcome(complete=False, error="simulator exploded")
    failed = record(fetch_reach, [(pb.Observation(phase=pb.PHASE_DONE, outcome=outcome), {})]).finish()
    with pytest.raises(RecordError, match="trial t-1 failed, it has no outcome: simulator exploded"):
        failed.require_outcome()
    with pytest.raises(RecordError, match="trial t-1 failed, it has no rollout"):
        failed.require_rollout()


def test_an_incomplete_outcome_without_a_reason_still_fails_with_one(fetch_reach: GoalTask):
    final = pb.Observation(phase=pb.PHASE_DONE, outcome=pb.TrialOutcome(complete=False))
    assert record(fetch_reach, [(final, {})]).finish().error == "the trial reported an incomplete outcome"


def test_a_completed_record_gives_its_outcome_and_rollout(fetch_reach: GoalTask):
    samples = trial_samples(fetch_reach, TurnConfig(mode="eval", seed=1, teacher_steps=1, student_steps=3))
    result = record(fetch_reach, samples, pb.MODE_EVAL).finish()
    assert result.require_outcome() is result.outcome
    assert result.require_rollout() is result.rollout
