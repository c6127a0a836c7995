"""Evaluation goals are independent of the start state they are played from (issue 12).

An evaluation turn's seed roots its start state; its goal must come from another stream. Drawing
both from ``default_rng(seed)`` replayed the layout's draws: on the racetrack about 70% of the
goals fell within 1 m of the spawn point (a free success), and on block goals sat near obstacles.
Each s0 here is compared with the uniform free-space distribution of its own layout, estimated
from an unrelated generator.
"""

from __future__ import annotations

import numpy as np
import pytest

from mtasp.tasks.catalog import make_task
from mtasp.tasks.driving.arena import Layout
from mtasp.trial.plan import evaluation_seed_set
from mtasp.trial.turn import TurnConfig, TurnMachine

TURNS = 200
REFERENCE_DRAWS = 300


def evaluation_pairs(task, seeds: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Each evaluation turn's spawn point and goal, and uniform free points of its own layout."""
    spawns, goals, references = [], [], []
    for i, seed in enumerate(seeds):
        machine = TurnMachine(task, TurnConfig(mode="eval", seed=int(seed), teacher_steps=1, student_steps=1))
        machine.start()
        spawns.append(Layout.from_bytes(machine.outcome.start_state.data).car[:2])
        goals.append(machine.outcome.goal)
        reference_rng = np.random.default_rng([987_654, i])  # unrelated to every project stream
        references.append(np.array([task.sample_random_goal(reference_rng) for _ in range(REFERENCE_DRAWS)]))
    return np.asarray(spawns), np.asarray(goals, dtype=np.float64), references


@pytest.fixture(scope="module", params=["driving-block", "driving-racetrack"])
def pairs(request):
    task = make_task(request.param)
    yield evaluation_pairs(task, evaluation_seed_set(0, TURNS))
    task.close()


def test_goals_fall_within_1m_of_spawn_no_more_often_than_uniform_free_space_predicts(pairs):
    spawns, goals, references = pairs
    near = np.linalg.norm(goals - spawns, axis=1) <= 1.0
    p = np.array([np.mean(np.linalg.norm(ref - spawn, axis=1) <= 1.0)
                  for ref, spawn in zip(references, spawns, strict=True)])
    # A one-sided binomial bound: the expected count plus 4 standard deviations (and 2 for
    # the estimate's own noise). The coupled sampler gave 132 of 200 on the racetrack.
    bound = p.sum() + 4 * np.sqrt(np.sum(p * (1 - p))) + 2
    assert near.sum() <= bound, f"{near.sum()} of {TURNS} goals within 1 m, uniform predicts {p.sum():.1f}"


def test_goal_distance_from_spawn_ranks_uniformly_within_its_own_layouts_distribution(pairs):
    spawns, goals, references = pairs
    # Probability integral transform: under independence each goal's distance is a uniform
    # quantile of its layout's free-space distance distribution, so the ranks average 0.5
    # (standard error 0.29 / sqrt(200) = 0.02). A bias towards or away from anything
    # spawn-related (obstacles, the spawn itself) moves the mean.
    ranks = np.array([np.mean(np.linalg.norm(ref - spawn, axis=1) < np.linalg.norm(goal - spawn))
                      for ref, spawn, goal in zip(references, spawns, goals, strict=True)])
    assert abs(ranks.mean() - 0.5) < 4 * 0.2887 / np.sqrt(TURNS), f"mean rank {ranks.mean():.3f}"


def test_goals_are_valid_and_differ_between_turns(pairs):
    _, goals, _ = pairs
    assert len(np.unique(goals.round(3), axis=0)) == TURNS


def test_fetch_push_evaluation_goals_are_not_the_objects_start_position():
    # The same coupling on FetchPush: gymnasium seeds the env's np_random exactly like
    # default_rng(seed), so the goal's first draws were the object's: 60% of the goals sat
    # on the object (distance 0, a success before any action).
    task = make_task("fetch-push")
    seeds = evaluation_seed_set(0, 60)
    solved, reference = 0, 0
    for i, seed in enumerate(seeds):
        machine = TurnMachine(task, TurnConfig(mode="eval", seed=int(seed), teacher_steps=1, student_steps=1))
        tick = machine.start()
        achieved = tick.observation.achieved_goal
        solved += bool(task.is_success(achieved, machine.outcome.goal))
        reference_rng = np.random.default_rng([987_654, i])
        reference += bool(task.is_success(achieved, task.sample_random_goal(reference_rng)))
    task.close()
    # The env's own goal distribution puts some goals within 5 cm of the object (reference).
    assert solved <= reference + 4 * np.sqrt(max(reference, 1)) + 2, (solved, reference)
