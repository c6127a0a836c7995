"""The trial plan of a run (mtasp.trial.plan) and the run config with its presets."""

from __future__ import annotations

import pytest

from mtasp.config.base import ConfigError
from mtasp.config.run import RunConfig, load_run_config, preset_names
from mtasp.trial.plan import evaluation_due, evaluation_trials, training_trials


def test_every_preset_loads_and_names_a_registered_task():
    assert {"driving-block", "driving-racetrack", "fetch-reach", "fetch-reach-quick"} <= set(preset_names())
    for name in preset_names():
        config = load_run_config(name)
        assert isinstance(config, RunConfig)
        assert config.algorithm().task == config.task


def test_overrides_apply_after_the_preset_and_bad_ones_are_named():
    sets = ["curriculum.n_teachers=3", "launcher.trials_in_flight=2"]
    config = load_run_config("fetch-reach-quick", None, sets)
    assert (config.curriculum.n_teachers, config.launcher.trials_in_flight) == (3, 2)
    with pytest.raises(ConfigError, match=r"launcher\.trial_timeout_s: must be in \(0, 86400\]"):
        load_run_config(None, None, ["launcher.trial_timeout_s=0"])
    with pytest.raises(ConfigError, match=r"services\.actors: expected an endpoint"):
        load_run_config(None, None, ["services.actors=grpc://host"])


def test_episodes_give_each_teacher_m_goals_with_stable_distinct_seeds():
    sets = ["curriculum.n_teachers=3", "curriculum.goals_per_teacher=2"]
    config = load_run_config("fetch-reach-quick", None, sets)
    plans = training_trials(config, "r", 4)
    assert [p.teacher_index for p in plans] == [0, 0, 1, 1, 2, 2]
    assert {p.episode_trials for p in plans} == {6}
    assert len({p.trial_id for p in plans}) == 6
    assert [p.seed for p in plans] == [p.seed for p in training_trials(config, "other-run", 4)]
    assert not {p.seed for p in plans} & {p.seed for p in training_trials(config, "r", 5)}
    assert plans[0].actor_seed(0, "teacher") != plans[0].actor_seed(0, "student")


def test_evaluation_rounds_reuse_the_same_goals_and_follow_eval_every():
    config = load_run_config("fetch-reach-quick", None, ["curriculum.episodes=7", "curriculum.eval_every=3",
                                                         "curriculum.train_intern=true"])
    assert [n for n in range(8) if evaluation_due(config, n)] == [0, 3, 6, 7]
    first, later = evaluation_trials(config, "r", 0), evaluation_trials(config, "r", 6)
    assert [p.seed for p in first] == [p.seed for p in later]
    assert {p.agent for p in first} == {"student", "intern"}
    assert all(p.mode == "eval" and p.episode_trials == config.curriculum.eval_episodes for p in first)


def test_an_evaluation_seed_gives_every_run_seed_the_same_goals() -> None:
    from mtasp.config import MTASPConfig, load_config
    from mtasp.trial.plan import evaluation_seeds

    def seeds(*overrides: str) -> list[int]:
        config = load_config(MTASPConfig, None, ["curriculum.eval_episodes=5", *overrides])
        return evaluation_seeds(config).tolist()

    assert seeds("seed=1", "curriculum.eval_seed=9") == seeds("seed=2", "curriculum.eval_seed=9")
    assert seeds("seed=1", "curriculum.eval_seed=9") != seeds("seed=1", "curriculum.eval_seed=10")
    assert seeds("seed=1") != seeds("seed=2")           # without it: derived from the run's seed, as before
    assert seeds("seed=9", "curriculum.eval_seed=9") != seeds("seed=9")
    # more goals extend the set: a run with 100 evaluation goals holds the 5 of a shorter one
    longer = seeds("curriculum.eval_seed=9", "curriculum.eval_episodes=100")
    assert seeds("curriculum.eval_seed=9") == longer[:5]
