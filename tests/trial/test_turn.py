"""The phase logic of one trial (mtasp.trial.turn.TurnMachine), on the real FetchReach task."""

from __future__ import annotations

import numpy as np
import pytest

from mtasp.learning.rewards import RewardTable
from mtasp.tasks.base import GoalTask
from mtasp.trial.turn import Tick, TurnConfig, TurnMachine

REWARDS = RewardTable(alpha=1.0, beta=1.0, gamma=3.0)


def play(machine: TurnMachine, policy) -> list[Tick]:
    """Run a whole turn; ``policy(tick) -> action``. Returns every tick, first to last."""
    ticks = [machine.start()]
    while not ticks[-1].done:
        ticks.append(machine.step(policy(ticks[-1])))
    return ticks


def random_policy(seed: int):
    rng = np.random.default_rng(seed)
    return lambda tick: rng.uniform(-1.0, 1.0, size=4).astype(np.float32)


def homing_policy(tick: Tick) -> np.ndarray:
    """Moves the gripper straight at the goal when there is one (FetchReach's action is dx, dy, dz)."""
    obs = tick.observation
    if obs.desired_goal is None:
        return np.array([0.6, 0.6, 0.6, 0.0], dtype=np.float32)
    delta = (obs.desired_goal - obs.achieved_goal) * 20.0
    return np.clip(np.append(delta, 0.0), -1.0, 1.0).astype(np.float32)


def still_student(tick: Tick) -> np.ndarray:
    """The teacher moves away from s0; goal-conditioned agents stay put (and so never succeed)."""
    if tick.observation.desired_goal is None:
        return np.array([0.6, 0.6, 0.6, 0.0], dtype=np.float32)
    return np.zeros(4, dtype=np.float32)


def phases(ticks: list[Tick]) -> list[str]:
    return [tick.role for tick in ticks]


def test_train_turn_runs_teacher_then_student_from_the_same_start(fetch_reach: GoalTask):
    config = TurnConfig(mode="train", seed=7, teacher_steps=5, student_steps=4, rewards=REWARDS)
    machine = TurnMachine(fetch_reach, config)
    ticks = play(machine, still_student)
    outcome = machine.outcome

    assert phases(ticks) == ["teacher"] * 5 + ["student"] * 4 + [None]
    # The teacher sees no goal; its goal is its last achieved goal, and the student starts over from s0.
    assert all(t.observation.desired_goal is None for t in ticks[:5])
    teacher_end = ticks[5].ended
    assert teacher_end.role == "teacher"
    assert teacher_end.truncated
    assert not teacher_end.terminated
    np.testing.assert_array_equal(outcome.goal, teacher_end.observation.achieved_goal)
    np.testing.assert_array_equal(ticks[5].observation.vector, ticks[0].observation.vector)
    np.testing.assert_array_equal(ticks[5].observation.desired_goal, outcome.goal)
    assert outcome.goal_valid
    assert outcome.steps == {"teacher": 5, "student": 4}
    assert outcome.attempted == {"student": True}
    # A student that stays at s0 does not reach the teacher's goal: R_T = +alpha, R_S = 0.
    assert outcome.success == {"student": False}
    assert outcome.rewards == {"teacher": REWARDS.alpha, "student": 0.0}


def test_student_phase_ends_on_success_and_the_teacher_is_penalised(fetch_reach: GoalTask):
    config = TurnConfig(mode="train", seed=11, teacher_steps=6, student_steps=40, rewards=REWARDS)
    machine = TurnMachine(fetch_reach, config)
    ticks = play(machine, homing_policy)
    outcome = machine.outcome

    assert outcome.success == {"student": True}
    assert outcome.steps["student"] < 40
    assert ticks[-1].ended.terminated
    assert not ticks[-1].ended.truncated
    assert fetch_reach.is_success(ticks[-1].observation.achieved_goal, outcome.goal)
    assert outcome.rewards == {"teacher": -REWARDS.alpha, "student": REWARDS.beta}


def test_an_invalid_goal_skips_the_student(fetch_reach: GoalTask, monkeypatch: pytest.MonkeyPatch):
    from mtasp.tasks.base import GoalValidity

    monkeypatch.setattr(fetch_reach, "goal_validity", lambda goal: GoalValidity(False, "out of the box"))
    machine = TurnMachine(fetch_reach, TurnConfig(mode="train", seed=1, teacher_steps=3, student_steps=5,
                                                  learners=("student", "intern"), rewards=REWARDS))
    ticks = play(machine, random_policy(1))
    outcome = machine.outcome

    assert phases(ticks) == ["teacher"] * 3 + [None]
    assert not outcome.goal_valid
    assert outcome.invalid_reason == "out of the box"
    assert outcome.attempted == {"student": False, "intern": False}
    assert outcome.rewards == {"teacher": -REWARDS.gamma}


def test_the_intern_attempts_the_students_goal_from_s0(fetch_reach: GoalTask):
    machine = TurnMachine(fetch_reach, TurnConfig(mode="train", seed=5, teacher_steps=4, student_steps=3,
                                                  learners=("student", "intern"), rewards=REWARDS))
    ticks = play(machine, still_student)
    assert phases(ticks) == ["teacher"] * 4 + ["student"] * 3 + ["intern"] * 3 + [None]
    intern_start = ticks[7]
    assert intern_start.ended.role == "student"
    np.testing.assert_array_equal(intern_start.observation.vector, ticks[0].observation.vector)
    np.testing.assert_array_equal(intern_start.observation.desired_goal, machine.outcome.goal)
    assert set(machine.outcome.rewards) == {"teacher", "student", "intern"}


def test_eval_turn_is_the_student_alone_on_a_seeded_random_goal(fetch_reach: GoalTask):
    def goal_of(seed: int) -> np.ndarray:
        config = TurnConfig(mode="eval", seed=seed, teacher_steps=1, student_steps=2)
        machine = TurnMachine(fetch_reach, config)
        ticks = play(machine, random_policy(3))
        assert phases(ticks) == ["student", "student", None]
        assert machine.outcome.teacher_index == -1
        assert "teacher" not in machine.outcome.rewards
        return machine.outcome.goal

    np.testing.assert_array_equal(goal_of(21), goal_of(21))
    assert not np.array_equal(goal_of(21), goal_of(22))
    assert fetch_reach.is_valid_goal(goal_of(21))


def test_an_offline_turn_restores_the_given_start_and_goal(fetch_reach: GoalTask):
    train = TurnMachine(fetch_reach, TurnConfig(mode="train", seed=9, teacher_steps=4, student_steps=3))
    original = play(train, random_policy(4))
    offline = TurnMachine(fetch_reach, TurnConfig(
        mode="offline", seed=0, teacher_steps=1, student_steps=3, learners=("intern",),
        given_start_state=train.outcome.start_state, given_goal=train.outcome.goal))
    ticks = play(offline, random_policy(4))
    assert phases(ticks) == ["intern"] * 3 + [None]
    np.testing.assert_array_equal(ticks[0].observation.vector, original[0].observation.vector)
    np.testing.assert_array_equal(ticks[0].observation.desired_goal, train.outcome.goal)


@pytest.mark.parametrize(("kwargs", "message"), [
    (dict(mode="play"), "mode"),
    (dict(mode="train", teacher_steps=0), "teacher_steps"),
    (dict(mode="train", learners=("intern",)), "need the student"),
    (dict(mode="eval", learners=("student", "intern")), "student alone"),
    (dict(mode="offline"), "given_start_state"),
    (dict(mode="train", learners=("teacher",)), "learners"),
])
def test_bad_turn_configs_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TurnConfig(**{"seed": 0, "teacher_steps": 2, "student_steps": 2, **kwargs})


def test_a_finished_turn_cannot_step_again(fetch_reach: GoalTask):
    machine = TurnMachine(fetch_reach, TurnConfig(mode="eval", seed=0, teacher_steps=1, student_steps=1))
    play(machine, random_policy(5))
    with pytest.raises(RuntimeError, match="over"):
        machine.step(np.zeros(4, dtype=np.float32))
    with pytest.raises(RuntimeError, match="one turn"):
        machine.start()


def test_a_turn_has_no_outcome_before_it_starts(fetch_reach: GoalTask):
    machine = TurnMachine(fetch_reach, TurnConfig(mode="eval", seed=0, teacher_steps=1, student_steps=1))
    with pytest.raises(RuntimeError, match="not started"):
        _ = machine.outcome
    machine.start()
    assert machine.outcome.require_goal().shape == fetch_reach.spec.goal.shape


# --- the turn without its (optional) intern ----------------------------------------------

def _train_turn(task, seed: int = 3) -> TurnMachine:
    machine = TurnMachine(task, TurnConfig("train", seed, teacher_steps=2, student_steps=3,
                                           learners=("student", "intern")))
    return machine


def _play(machine: TurnMachine, tick, action, until=None):
    while not tick.done and tick.role != until:
        tick = machine.step(action)
    return tick


def test_an_intern_that_leaves_before_its_phase_is_not_attempted(fetch_reach):
    machine = _train_turn(fetch_reach)
    tick = machine.start()
    assert machine.leave("intern") is None  # not acting: its phase is dropped
    tick = _play(machine, tick, np.zeros(fetch_reach.spec.action.size, np.float32))
    outcome = machine.outcome
    if outcome.goal_valid:
        assert outcome.attempted == {"student": True, "intern": False}
        assert "intern" not in outcome.rewards
        assert outcome.steps["intern"] == 0


def test_an_intern_that_leaves_mid_phase_ends_it_truncated_and_the_turn_ends(fetch_reach):
    zero = np.zeros(fetch_reach.spec.action.size, np.float32)
    away = np.full(fetch_reach.spec.action.size, 0.5, np.float32)  # the teacher's goal is not s0's
    for seed in range(10):  # a seed whose teacher goal is valid, so the intern plays
        machine = _train_turn(fetch_reach, seed)
        tick = _play(machine, machine.start(), away, until="intern")
        if tick.role == "intern":
            break
    else:
        pytest.skip("no valid teacher goal in 10 seeds")
    tick = machine.step(zero)
    left = machine.leave("intern")
    assert left is not None
    assert left.done
    assert left.ended.role == "intern"
    assert left.ended.truncated
    assert not left.ended.terminated
    assert machine.outcome.steps["intern"] == 1
    assert machine.outcome.success["intern"] is False
    with pytest.raises(ValueError, match="optional learner"):
        machine.leave("student")
