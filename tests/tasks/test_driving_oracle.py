"""The driving tasks' reachability oracle and the random floor, at the presets' horizons.

These pin the ceiling and the floor that the presets' ``student_steps`` were chosen from
(docs/driving.md, benchmarks/driving_oracle.py on 200 goals): the oracle must reach at least
90% of block goals and 80% of racetrack goals, and a random policy at most 10%.
"""

from __future__ import annotations

import numpy as np
import pytest

from mtasp.config.run import load_run_config
from mtasp.learning.loop import task_options
from mtasp.learning.policy import RandomPolicy
from mtasp.seeding import generator
from mtasp.tasks.base import TaskObservation
from mtasp.tasks.catalog import make_task
from mtasp.tasks.driving.oracle import OracleDriver, smooth, success_rate
from mtasp.trial.plan import evaluation_seed_set

CEILING = {"driving-block": 0.9, "driving-racetrack": 0.8}


@pytest.fixture(scope="module", params=sorted(CEILING))
def task_and_horizon(request):
    config = load_run_config(request.param).algorithm()
    # the preset's own simulation (racetrack: rigid walls)
    task = make_task(config.task, **task_options(config))
    yield task, config.curriculum.student_steps
    task.close()


@pytest.mark.slow
def test_the_oracle_reaches_the_presets_ceiling_on_40_fixed_evaluation_goals(task_and_horizon):
    task, horizon = task_and_horizon
    rate, steps = success_rate(task, OracleDriver(task), evaluation_seed_set(0, 40), horizon)
    assert rate >= CEILING[task.spec.name], f"oracle {rate:.3f} in {horizon} steps"
    assert max(s for s in steps if s <= horizon) > horizon / 2  # the horizon is not slack everywhere


@pytest.mark.slow
def test_a_random_policy_stays_at_or_below_10_percent(task_and_horizon):
    task, horizon = task_and_horizon
    driver = RandomPolicy(task.spec, generator(0, "actions"))
    rate, _ = success_rate(task, driver, evaluation_seed_set(0, 100), horizon)
    assert rate <= 0.10, f"random {rate:.3f} in {horizon} steps"


def test_the_old_100_step_horizon_leaves_most_block_goals_out_of_reach():
    task = make_task("driving-block")
    rate, _ = success_rate(task, OracleDriver(task), evaluation_seed_set(0, 20), 100)
    task.close()
    assert rate <= 0.35  # 18.5% of 200 goals: the reason the presets' horizons changed


def test_planned_paths_keep_clear_of_walls_and_end_at_the_goal():
    task = make_task("driving-block")
    driver = OracleDriver(task)
    for seed in evaluation_seed_set(3, 5):
        task.reset(int(seed))
        goal = task.sample_random_goal(np.random.default_rng(int(seed)))
        path = driver.planner.plan(task.observe().vector[:2].astype(np.float64), goal.astype(np.float64))
        assert path is not None
        np.testing.assert_allclose(path[-1], goal, atol=1e-6)
        # Smoothing may cut the grid's corners a little, never into a wall (the car's half width is 0.25 m).
        inner = path[4:-4]
        assert driver.planner.clearance_at(inner).min() > 0.25
    task.close()


def test_smoothing_keeps_the_ends_and_resamples_evenly():
    path = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    out = smooth(path, half_width=0.5)
    np.testing.assert_allclose(out[[0, -1]], path[[0, -1]])
    assert np.allclose(np.linalg.norm(np.diff(out, axis=0), axis=1).max(), 0.25, atol=0.1)


def test_the_oracle_refuses_a_teacher_seat():
    task = make_task("driving-racetrack")
    task.reset(0)
    observation: TaskObservation = task.observe()
    with pytest.raises(ValueError, match="needs a goal"):
        OracleDriver(task).act(observation)
    task.close()


def test_the_oracle_replays_an_evaluation_turn_it_has_just_driven():
    task = make_task("driving-block")
    driver, seeds = OracleDriver(task), evaluation_seed_set(0, 1)
    first, _ = success_rate(task, driver, seeds, 300)
    again, steps = success_rate(task, driver, seeds, 300)  # same s0 and goal: it must plan afresh
    fresh, fresh_steps = success_rate(task, OracleDriver(task), seeds, 300)
    task.close()
    assert first == again == fresh == 1.0
    assert steps == fresh_steps
