"""The protobuf boundary (mtasp.trial.codec): exact round trips with explicit dtypes, clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from mtasp.learning.maps import packed_size
from mtasp.learning.rewards import RewardTable
from mtasp.spec import pb
from mtasp.tasks.base import GoalTask, StartState, TaskObservation
from mtasp.trial import codec
from mtasp.trial.turn import PhaseEnd, Tick, TurnConfig, TurnMachine, TurnOutcome


def assert_same_observation(a: TaskObservation, b: TaskObservation) -> None:
    for name in ("vector", "achieved_goal", "desired_goal", "occupancy_map"):
        left, right = getattr(a, name), getattr(b, name)
        if left is None:
            assert right is None, name
            continue
        assert right.dtype == left.dtype, name
        np.testing.assert_array_equal(left, right, err_msg=name)


def wire(message):
    """What the other side parses: serialised bytes, parsed into a fresh message."""
    copy = type(message)()
    copy.ParseFromString(message.SerializeToString())
    return copy


def test_arrays_travel_as_little_endian_float32():
    data = codec.encode_array(np.array([1.5, -2.0], dtype=np.float64))
    assert data == np.array([1.5, -2.0], dtype="<f4").tobytes()
    decoded = codec.decode_array(data, (2,), "x")
    assert decoded.dtype == np.float32
    assert decoded.flags.writeable
    with pytest.raises(codec.CodecError, match=r"x: 8 bytes, expected 12 \(float32\[3\]\)"):
        codec.decode_array(data, (3,), "x")


def test_fetch_reach_observations_round_trip(fetch_reach: GoalTask):
    fetch_reach.reset(3)
    fetch_reach.set_goal(None)
    teacher_view = fetch_reach.step(np.full(4, 0.3, dtype=np.float32))
    message = wire(codec.encode_observation(Tick("teacher", 1, teacher_view), fetch_reach.spec))
    assert codec.message_role(message) == "teacher"
    assert message.step == 1
    assert_same_observation(codec.decode_observation(message, fetch_reach.spec), teacher_view)

    fetch_reach.set_goal(fetch_reach.achieved_goal() + 0.05)
    student_view = fetch_reach.observe()
    message = wire(codec.encode_observation(Tick("student", 0, student_view), fetch_reach.spec))
    assert_same_observation(codec.decode_observation(message, fetch_reach.spec), student_view)


def test_driving_maps_round_trip_with_the_goal_channel_redrawn():
    pytest.importorskip("pybullet")
    from mtasp.tasks.catalog import make_task

    task = make_task("driving-block")
    try:
        task.reset(5)
        task.set_goal(None)
        teacher_view = task.step(np.array([1.0, 0.2], dtype=np.float32))
        task.set_goal(task.sample_random_goal(np.random.default_rng(0)))
        student_view = task.observe()
        for role, view in (("teacher", teacher_view), ("student", student_view)):
            message = wire(codec.encode_observation(Tick(role, 0, view), task.spec))
            # The learner's storage format on the wire: two bit-packed channels (car, obstacles).
            assert len(message.state.packed_map) == packed_size(task.spec) < 2 * 75 * 75 / 7
            assert_same_observation(codec.decode_observation(message, task.spec), view)
    finally:
        task.close()


def test_actions_round_trip_and_idle_actions_are_refused(fetch_reach: GoalTask):
    values = np.array([0.1, -0.2, 0.3, 1.0], dtype=np.float32)
    message = wire(codec.encode_action(values, policy_version=7))
    assert message.policy_version == 7
    np.testing.assert_array_equal(codec.decode_action(message, fetch_reach.spec), values)
    with pytest.raises(codec.CodecError, match="idle"):
        codec.decode_action(codec.idle_action(), fetch_reach.spec)
    with pytest.raises(codec.CodecError, match=r"action\.values"):
        codec.decode_action(pb.Action(values=b"\0" * 12), fetch_reach.spec)


def test_outcomes_round_trip(fetch_reach: GoalTask):
    machine = TurnMachine(fetch_reach, TurnConfig(mode="train", seed=2, teacher_steps=3, student_steps=2,
                                                  learners=("student", "intern"), teacher_index=1))
    tick = machine.start()
    while not tick.done:
        tick = machine.step(np.full(4, 0.5, dtype=np.float32))
    decoded = codec.decode_outcome(wire(codec.encode_outcome(machine.outcome)), fetch_reach.spec)
    expected = machine.outcome
    assert decoded.start_state == expected.start_state
    np.testing.assert_array_equal(decoded.goal, expected.goal)
    for name in ("mode", "teacher_index", "learners", "goal_valid", "invalid_reason", "steps", "attempted",
                 "success", "rewards"):
        assert getattr(decoded, name) == getattr(expected, name), name


def test_an_invalid_goal_outcome_keeps_the_unplayed_learner(fetch_reach: GoalTask):
    outcome = TurnOutcome("train", 0, StartState("fetch-reach", b"s0"), learners=("student",),
                          goal=np.zeros(3, np.float32), goal_valid=False, invalid_reason="too far",
                          steps={"teacher": 4, "student": 0}, attempted={"student": False},
                          success={"student": False}, rewards={"teacher": -2.0})
    decoded = codec.decode_outcome(wire(codec.encode_outcome(outcome)), fetch_reach.spec)
    assert decoded.attempted == {"student": False}
    assert decoded.rewards == {"teacher": -2.0}
    assert decoded.invalid_reason == "too far"


def test_env_config_round_trip(fetch_reach: GoalTask):
    start = fetch_reach.reset(4)
    turn = TurnConfig(mode="offline", seed=9, teacher_steps=5, student_steps=6, learners=("intern",),
                      rewards=RewardTable(alpha=0.1, beta=0.7, gamma=0.3), given_start_state=start,
                      given_goal=np.array([1.3, 0.7, 0.5], np.float32))
    trial = pb.TrialConfig(run_id="r1", episode=3, mode=pb.MODE_OFFLINE, trial_index=2, episode_trials=8)
    message = wire(codec.encode_env_config("fetch-reach", turn, trial))
    assert message.trial == trial
    decoded = codec.decode_env_config(message, ("intern",), fetch_reach.spec)
    assert decoded.rewards == turn.rewards  # doubles on the wire: 0.1 stays 0.1
    assert decoded.given_start_state == start
    np.testing.assert_array_equal(decoded.given_goal, turn.given_goal)
    assert (decoded.mode, decoded.seed, decoded.teacher_steps, decoded.student_steps) == ("offline", 9, 5, 6)


def test_phase_end_and_final_observation_carry_the_outcome(fetch_reach: GoalTask):
    fetch_reach.reset(1)
    view = fetch_reach.observe()
    outcome = TurnOutcome("eval", -1, StartState("fetch-reach", b"x"), learners=("student",),
                          goal=view.achieved_goal, goal_valid=True, steps={"student": 1},
                          attempted={"student": True}, success={"student": True}, rewards={"student": 1.0})
    tick = Tick(None, 1, view, PhaseEnd("student", view, terminated=True, truncated=False))
    message = wire(codec.encode_observation(tick, fetch_reach.spec, outcome))
    assert codec.message_role(message) is None
    assert message.ended.phase == pb.PHASE_STUDENT
    assert message.ended.terminated
    assert message.outcome.complete
    assert message.outcome.student_success
    failed = wire(codec.encode_observation(tick, fetch_reach.spec, outcome, error="boom"))
    assert not failed.outcome.complete
    assert failed.outcome.error == "boom"
