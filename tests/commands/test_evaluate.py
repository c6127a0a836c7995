"""``mtasp eval``'s evaluation turns: by default exactly the run's own, ``eval_seed`` included."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from mtasp.commands.evaluate import add_arguments, evaluation_turn_seeds
from mtasp.config.run import load_run_config
from mtasp.errors import UserError
from mtasp.trial.plan import evaluation_seed_set, evaluation_seeds


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args(["runs/x", *argv])


@pytest.mark.parametrize("eval_seed", [None, 20261215])
def test_by_default_mtasp_eval_plays_the_runs_own_evaluation_turns(eval_seed):
    overrides = ["seed=3", "curriculum.eval_episodes=50"]
    overrides += [] if eval_seed is None else [f"curriculum.eval_seed={eval_seed}"]
    config = load_run_config("driving-block", None, overrides)
    np.testing.assert_array_equal(evaluation_turn_seeds(_args(), config, 50), evaluation_seeds(config))
    # more episodes extend the run's set
    np.testing.assert_array_equal(evaluation_turn_seeds(_args(), config, 80)[:50], evaluation_seeds(config))


def test_seed_and_eval_seed_choose_another_set():
    config = load_run_config("driving-block", None, ["seed=3", "curriculum.eval_seed=20261215"])
    run_set = evaluation_turn_seeds(_args(), config, 20)
    by_seed = evaluation_turn_seeds(_args("--seed", "9"), config, 20)
    np.testing.assert_array_equal(by_seed, evaluation_seed_set(9, 20))
    shared = evaluation_turn_seeds(_args("--eval-seed", "7"), config, 20)
    np.testing.assert_array_equal(shared, evaluation_seed_set(123, 20, 7))  # whatever the run seed
    assert len({tuple(run_set), tuple(by_seed), tuple(shared)}) == 3


def test_bad_evaluation_seeds_are_named():
    config = load_run_config("driving-block")
    with pytest.raises(UserError, match="--seed or --eval-seed, not both"):
        evaluation_turn_seeds(_args("--seed", "1", "--eval-seed", "2"), config, 5)
    with pytest.raises(UserError, match=r"--eval-seed must be in \[0, 4294967295\], got -1"):
        evaluation_turn_seeds(_args("--eval-seed", "-1"), config, 5)
