"""The named random streams of mtasp.seeding: distinct, reproducible, and validated."""

from __future__ import annotations

import numpy as np
import pytest

from mtasp.seeding import STREAMS, derive_seed, generator, seed_sequence


def test_every_stream_has_its_own_id_and_numbers():
    assert len(set(STREAMS.values())) == len(STREAMS)
    first = {name: generator(0, name).integers(2**62) for name in STREAMS}
    assert len(set(first.values())) == len(STREAMS)


def test_a_stream_is_reproducible_and_its_path_matters():
    assert generator(3, "actors", 1, 2).random() == generator(3, "actors", 1, 2).random()
    assert generator(3, "actors", 1, 2).random() != generator(3, "actors", 2, 1).random()
    assert derive_seed(3, "train-trials", 0, 0) != derive_seed(4, "train-trials", 0, 0)
    assert 0 <= derive_seed(3, "train-trials", 0, 0) < 2**31


def test_no_stream_is_the_bare_seed_or_a_spawned_child_of_it():
    # default_rng(seed) and SeedSequence(seed).spawn(k) are what the code used before; the
    # learner's old spawn(3)[0] was the in-process loop's spawn(2)[0].
    bare = [np.random.default_rng(5).random()]
    bare += [np.random.default_rng(child).random() for child in np.random.SeedSequence(5).spawn(4)]
    assert not {generator(5, name).random() for name in STREAMS} & set(bare)


def test_unknown_streams_and_negative_seeds_are_refused():
    with pytest.raises(KeyError, match="unknown random stream 'noise'"):
        seed_sequence(0, "noise")
    with pytest.raises(ValueError, match="non-negative"):
        seed_sequence(-1, "goal")
