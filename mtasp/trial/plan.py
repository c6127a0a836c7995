"""Which trials a run plays, in which order, with which seeds: Algorithm 1 as a trial plan.

Episode ``e`` (0-based) has ``N * m`` training trials; trial ``i`` is teacher ``i // m``'s.
An evaluation round (``eval_episodes`` trials of the student alone on random goals, and as
many for the intern when it trains) runs after ``n`` episodes of training whenever ``n`` is
a multiple of ``eval_every``, and after the last episode, as the in-process loop does; it
uses the same start states and goals every round, so the curve compares like with like.

Seeds are pure functions of the run's seed and the trial's place in the plan, so a run
plays the same turns whatever the number of trials in flight. Each comes from its own named
stream of :mod:`mtasp.seeding` (``train-trials``, ``actors``, ``evaluation``): evaluation
turns never share a start state or a goal with training turns.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mtasp.config.algorithm import MTASPConfig
from mtasp.roles import ROLES, learners
from mtasp.seeding import derive_seed, seed_sequence
from mtasp.tasks.base import StartState
from mtasp.trial.turn import Mode

# The first entropy word of the evaluation goals' seed sequence with ``curriculum.eval_seed``
# ("eval" in ASCII): it keeps that sequence apart from the training ones, which start with the seed.
EVALUATION_NAMESPACE = 0x6576616C


@dataclass(frozen=True)
class TrialPlan:
    """One trial to start. ``episode``: the episode index (train) or episodes trained (eval)."""

    trial_id: str
    mode: Mode
    episode: int
    index: int
    episode_trials: int
    seed: int
    teacher_index: int = -1
    agent: str = "student"
    start_state: StartState | None = field(default=None, compare=False)  # offline: the recorded s0
    goal: np.ndarray | None = field(default=None, compare=False)         # offline: the recorded goal

    def actor_seed(self, run_seed: int, role: str) -> int:
        """The exploration-noise seed of ``role`` in this trial."""
        return derive_seed(run_seed, "actors", self.mode == "eval", self.episode, self.index,
                           ROLES.index(role))


def evaluation_seeds(config: MTASPConfig) -> np.ndarray:
    """The evaluation turns' seeds, the same set every round; ``run_algorithm1`` uses them too.

    With ``curriculum.eval_seed`` set, they come from a seed sequence of their own (entropy
    ``[EVALUATION_NAMESPACE, eval_seed]``; every training stream derives from the run's
    ``seed`` instead), so they are the same whatever the run's ``seed`` or config; otherwise
    from the run seed's ``evaluation`` stream (:mod:`mtasp.seeding`). Either way a longer set
    extends a shorter one, and each seed roots its turn's s0 and, independently, its goal
    (:class:`~mtasp.trial.turn.TurnMachine`).
    """
    c = config.curriculum
    return evaluation_seed_set(config.seed, c.eval_episodes, c.eval_seed)


def evaluation_seed_set(seed: int, count: int, eval_seed: int | None = None) -> np.ndarray:
    """``count`` evaluation turn seeds (a prefix of any longer set) of run seed ``seed``, or of
    the evaluation namespace's ``eval_seed`` when it is given."""
    if eval_seed is not None:
        stream = np.random.SeedSequence([EVALUATION_NAMESPACE, eval_seed])
    else:
        stream = seed_sequence(seed, "evaluation")
    return np.random.default_rng(stream).integers(2**31, size=count)


def training_trials(config: MTASPConfig, run_id: str, episode: int) -> list[TrialPlan]:
    c = config.curriculum
    count = c.n_teachers * c.goals_per_teacher
    return [TrialPlan(trial_id=f"{run_id}-e{episode:05d}-{i:04d}", mode="train", episode=episode, index=i,
                      episode_trials=count, seed=derive_seed(config.seed, "train-trials", episode, i),
                      teacher_index=i // c.goals_per_teacher)
            for i in range(count)]


def evaluation_due(config: MTASPConfig, episodes_trained: int) -> bool:
    c = config.curriculum
    return episodes_trained % c.eval_every == 0 or episodes_trained == c.episodes


def evaluation_trials(config: MTASPConfig, run_id: str, episodes_trained: int) -> list[TrialPlan]:
    """The evaluation round after ``episodes_trained`` episodes (student, then intern if trained)."""
    seeds = evaluation_seeds(config)
    agents = learners(config.curriculum.train_intern)
    return [TrialPlan(trial_id=f"{run_id}-v{episodes_trained:05d}-{agent}-{j:04d}", mode="eval",
                      episode=episodes_trained, index=j, episode_trials=len(seeds), seed=int(seed),
                      agent=agent)
            for agent in agents for j, seed in enumerate(seeds)]
