"""The paper's reward table, and the transitions the learner derives from a rollout."""

from __future__ import annotations

import numpy as np
import pytest

from mtasp.config import ConfigError, CurriculumConfig
from mtasp.learning.agents import future_hindsight, goal_transitions, teacher_transitions
from mtasp.learning.networks import ActionScaler
from mtasp.learning.rewards import RewardTable
from mtasp.trial.rollout import Phase
from tests.learning.toy import ToyTask, toy_spec

TABLE = RewardTable(alpha=1.0, beta=5.0, gamma=3.0)
SPEC = toy_spec()
SCALER = ActionScaler(SPEC)
SUCCESS = ToyTask().is_success


@pytest.mark.parametrize(("valid", "reached", "teacher", "student"), [
    (True, True, -1.0, 5.0),
    (True, False, 1.0, 0.0),
    (False, False, -3.0, 0.0),
])
def test_reward_table(valid: bool, reached: bool, teacher: float, student: float) -> None:
    assert TABLE.teacher(valid, reached) == teacher
    assert TABLE.student(reached) == student


def test_beta_defaults_to_the_task_success_reward_and_gamma_must_exceed_alpha() -> None:
    assert RewardTable.from_config(CurriculumConfig(beta=None), SPEC).beta == SPEC.success_reward
    assert RewardTable.from_config(CurriculumConfig(beta=2.5), SPEC).beta == 2.5
    with pytest.raises(ConfigError, match="gamma"):
        CurriculumConfig(alpha=2.0, gamma=2.0)


def _phase(points: list[list[float]], goal: list[float] | None = None) -> Phase:
    points = np.asarray(points, np.float32)
    vectors = np.concatenate([points, np.zeros_like(points)], axis=1)
    actions = np.diff(points, axis=0) * 10  # 0.1 * action per step
    return Phase(vectors=vectors, achieved_goals=points, actions=actions,
                 desired_goal=None if goal is None else np.asarray(goal, np.float32),
                 truncated=True)


def test_teacher_is_rewarded_on_its_last_step_only_which_is_terminal() -> None:
    out = teacher_transitions(_phase([[0, 0], [0.1, 0], [0.2, 0], [0.3, 0]]), -3.0, SCALER, teacher=2)
    assert out["reward"].tolist() == [0.0, 0.0, -3.0]
    assert out["terminated"].tolist() == [False, False, True]
    assert out["teacher"].tolist() == [2, 2, 2]
    np.testing.assert_allclose(out["action"], [[1, 0]] * 3, atol=1e-5)  # normalised actions


def test_goal_transitions_are_cut_at_the_first_success_which_is_terminal() -> None:
    # passes within 0.1 of the goal (0.22, 0) at step 2 and wanders on: a demonstration relabelled with g
    phase = _phase([[0, 0], [0.1, 0], [0.2, 0], [0.3, 0], [0.4, 0]])
    out = goal_transitions(phase, np.array([0.22, 0.0]), SUCCESS, TABLE, SCALER, teacher=0)
    assert out["reward"].tolist() == [0.0, 5.0]
    assert out["terminated"].tolist() == [False, True]
    assert out["truncated"].tolist() == [False, False]
    np.testing.assert_allclose(out["goal"], [[0.22, 0.0]] * 2)


def test_a_failed_attempt_ends_truncated_with_no_reward() -> None:
    phase = _phase([[0, 0], [0.1, 0], [0.2, 0]], goal=[0.9, 0.9])
    out = goal_transitions(phase, phase.desired_goal, SUCCESS, TABLE, SCALER, teacher=-1)
    assert out["reward"].tolist() == [0.0, 0.0]
    assert out["terminated"].tolist() == [False, False]
    assert out["truncated"].tolist() == [False, True]


def test_future_hindsight_relabels_with_later_achieved_goals() -> None:
    phase = _phase([[0, 0], [0.15, 0], [0.3, 0], [0.45, 0]], goal=[0.9, 0.9])  # 0.15 apart
    out = future_hindsight(phase, SUCCESS, TABLE, SCALER, -1, copies=50, rng=np.random.default_rng(0))
    assert len(out["reward"]) == 3 * 50
    step = np.rint(out["vector"][:, 0] / 0.15).astype(int)
    goal_step = np.rint(out["goal"][:, 0] / 0.15).astype(int)
    assert np.all(goal_step > step)  # always a later achieved goal
    assert set(np.unique(goal_step[step == 0])) == {1, 2, 3}
    reached = goal_step == step + 1
    assert np.array_equal(out["terminated"], reached)
    assert np.array_equal(out["reward"], np.where(reached, 5.0, 0.0))
