"""Episode gating (mtasp.run.gating) with bare records: whole rounds, episodes wait for evaluations."""

from __future__ import annotations

from mtasp.config.run import load_run_config
from mtasp.run.gating import EpisodeGate, TrainedEpisode
from mtasp.trial.record import TrialRecord


def config(**sets):
    overrides = ["curriculum.n_teachers=2", "curriculum.goals_per_teacher=2", "curriculum.episodes=10",
                 "curriculum.eval_every=2", "curriculum.eval_episodes=3",
                 *(f"{key}={value}" for key, value in sets.items())]
    return load_run_config("fetch-reach-quick", overrides=overrides)


def record(mode: str, episode: int, index: int, trials: int, agent: str = "student") -> TrialRecord:
    return TrialRecord(f"{mode}-{episode}-{index}", mode, episode, index, trials, agent, samples=1,
                       outcome=None, rollout=None)


def test_a_round_is_handed_over_whole_and_in_trial_order_whatever_the_arrival_order():
    gate = EpisodeGate(config())
    arrivals = [record("train", 0, index, 4) for index in (2, 0, 3)]
    assert [gate.add(r) for r in arrivals] == [None, None, None]
    assert gate.pending() == {"train/0/student": 3}
    whole = gate.add(record("train", 0, 1, 4))
    assert [r.trial_index for r in whole] == [0, 1, 2, 3]
    assert gate.pending() == {}


def test_rounds_of_other_modes_episodes_and_agents_fill_apart():
    gate = EpisodeGate(config())
    assert gate.add(record("train", 1, 0, 2)) is None
    assert gate.add(record("eval", 1, 0, 2)) is None
    assert gate.add(record("eval", 1, 0, 2, agent="intern")) is None
    assert gate.add(record("train", 2, 0, 2)) is None
    assert len(gate.pending()) == 4
    assert [r.trial_id for r in gate.add(record("eval", 1, 1, 2))] == ["eval-1-0", "eval-1-1"]


def test_an_episode_trained_beside_an_evaluation_round_waits_for_it():
    gate = EpisodeGate(config())  # eval_every = 2: a round on the weights of episode 0, 2, 4...
    gate.trained(TrainedEpisode(1, {"coverage": 0.5}))
    assert gate.take_ready() is None
    assert gate.ready is not None
    gate.round_evaluated(0, "student")
    ready = gate.take_ready()
    assert ready == TrainedEpisode(1, {"coverage": 0.5})
    assert gate.take_ready() is None  # committed once


def test_an_episode_with_no_evaluation_due_goes_out_at_once():
    gate = EpisodeGate(config())
    gate.trained(TrainedEpisode(2))  # started from the weights of episode 1: no round due
    assert gate.take_ready() == TrainedEpisode(2)


def test_the_last_episode_waits_for_the_evaluation_of_every_trained_agent():
    gate = EpisodeGate(config(**{"curriculum.train_intern": "true"}))
    gate.trained(TrainedEpisode(1))
    gate.round_evaluated(0, "student")
    assert gate.take_ready() is None  # the intern's round is not in yet
    gate.round_evaluated(0, "intern")
    assert gate.take_ready() == TrainedEpisode(1)


def test_the_evaluated_rounds_are_the_trial_reports_list():
    evaluated: list[str] = []
    gate = EpisodeGate(config(), evaluated)
    gate.round_evaluated(4, "student")
    assert evaluated == ["4/student"]
