"""The project's random streams: one named, documented stream per use, all from one run seed.

Every random draw in a run comes from a stream named here, so two uses never share (or
replay) each other's numbers. A stream is ``numpy.random.SeedSequence([seed, STREAMS[name],
*path])``: the run seed, the stream's fixed id, and the draw's place (episode, trial, role...).
SeedSequence hashes the whole list, so streams with different names or paths are
statistically independent, and a stream's numbers do not depend on how many draws any other
stream made (changing the exploration noise does not move the start states).

Run-level streams (``seed`` is the run's ``config.seed``):

=================  ====  ===========================================================
name               id    what it seeds
=================  ====  ===========================================================
train-trials       1     the start-state seed of every training turn (episode, trial)
actors             2     the exploration noise of one actor (eval?, episode, trial, role)
offline-trials     3     the seeds of offline turns (episode, trial): only their actors' noise
evaluation         4     the evaluation turns' seeds: the same set every round, apart
                         from every training stream (``curriculum.eval_seed`` replaces it
                         with a namespace of its own: ``mtasp.trial.plan``)
learner            5     the learner: network init, replay sampling, hindsight goals
in-process-play    6     ``mtasp local``'s exploration noise, one stream per rollout (episode,
                         trial; its turns use train-trials, so the in-process and the
                         distributed run play the same s0s)
=================  ====  ===========================================================

Turn-level streams (``seed`` is one turn's seed, :class:`~mtasp.trial.turn.TurnConfig.seed`):

=================  ====  ===========================================================
goal               11    an evaluation (or no-curriculum) turn's random goal, apart from
                         its s0: the turn seed itself is passed to ``task.reset``
actions            12    the in-process actors' generator in an evaluation turn
=================  ====  ===========================================================

Task-level streams (inside a driving task's ``reset(seed)``): ``layout`` (20, the
obstacles) and ``spawn`` (21, the car's pose given the obstacles).
"""

from __future__ import annotations

import numpy as np

STREAMS: dict[str, int] = {
    "train-trials": 1, "actors": 2, "offline-trials": 3, "evaluation": 4, "learner": 5,
    "in-process-play": 6,
    "goal": 11, "actions": 12,
    "layout": 20, "spawn": 21,
}


def seed_sequence(seed: int, stream: str, *path: int) -> np.random.SeedSequence:
    """The SeedSequence of ``stream`` at ``path`` under ``seed``; a ``KeyError`` names an unknown stream."""
    if stream not in STREAMS:
        raise KeyError(f"unknown random stream '{stream}'; known: {', '.join(STREAMS)}")
    values = [int(seed), STREAMS[stream], *(int(p) for p in path)]
    if any(v < 0 for v in values):
        raise ValueError(f"seeds and stream paths must be non-negative integers, got {values}")
    return np.random.SeedSequence(values)


def generator(seed: int, stream: str, *path: int) -> np.random.Generator:
    """A fresh generator on ``stream`` at ``path`` (the same numbers every time it is made)."""
    return np.random.default_rng(seed_sequence(seed, stream, *path))


def derive_seed(seed: int, stream: str, *path: int) -> int:
    """A 31-bit integer seed for ``stream`` at ``path`` (for configs and protobuf fields)."""
    return int(seed_sequence(seed, stream, *path).generate_state(1)[0] >> 1)
