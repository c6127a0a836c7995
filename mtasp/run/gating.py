"""Episode gating: which trials complete a round, and when a trained episode may go out.

The trainer learns from whole rounds only. :class:`EpisodeGate` collects the records of
each round (a training episode, or one agent's evaluation round) until all of its trials
are in, and hands the round over in trial order, so that what the learner sees does not
depend on the order the trials ended in.

A trained episode ``e + 1`` is *committed* (checkpointed if due, then announced, which
lets the launcher start the next episode) only once the evaluation round that ran beside
it, on the weights of ``e``, is in too. Every checkpoint then holds whole rounds, and the
announcement of ``e + 1`` tells the launcher that everything of ``e`` has arrived.

The gate holds no learner and does no I/O: :class:`~mtasp.run.core.TrainerCore` asks it.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

from mtasp.config.algorithm import MTASPConfig
from mtasp.trial.plan import evaluation_due, evaluation_trials
from mtasp.trial.record import TrialRecord
from mtasp.trial.reports import evaluation_key

RoundKey = tuple[str, int, str]   # (mode, episode, agent)


@dataclass
class TrainedEpisode:
    """An episode whose updates ran, waiting to be committed; ``summary`` goes in its announcement."""

    episodes_trained: int
    summary: dict[str, float] = field(default_factory=dict)


class EpisodeGate:
    """Rounds in, in trial order; trained episodes out once their evaluation round is in."""

    def __init__(self, config: MTASPConfig, evaluated: list[str] | None = None) -> None:
        self.config = config
        # "EPISODES/AGENT" of each evaluation round that is in (shared with the trial report).
        self.evaluated = evaluated if evaluated is not None else []
        self.ready: TrainedEpisode | None = None
        self._pending: dict[RoundKey, list[TrialRecord]] = defaultdict(list)
        self._eval_agents = sorted({plan.agent for plan in evaluation_trials(config, "", 0)})

    def add(self, record: TrialRecord) -> list[TrialRecord] | None:
        """Take ``record``; its whole round, sorted by trial index, once this completes it."""
        key = (record.mode, record.episode, record.agent)
        bucket = self._pending[key]
        bucket.append(record)
        if len(bucket) < record.episode_trials:
            return None
        del self._pending[key]
        return sorted(bucket, key=lambda r: r.trial_index)

    def trained(self, episode: TrainedEpisode) -> None:
        """An episode's updates ran: it waits for :meth:`take_ready`."""
        self.ready = episode

    def round_evaluated(self, episodes_trained: int, agent: str) -> None:
        self.evaluated.append(evaluation_key(episodes_trained, agent))

    def take_ready(self) -> TrainedEpisode | None:
        """The trained episode that may be committed now (once), or None.

        It may when no evaluation round was due on the weights it started from, or when
        that round is in for every evaluated agent.
        """
        if self.ready is None:
            return None
        before = self.ready.episodes_trained - 1
        if evaluation_due(self.config, before) and any(
                evaluation_key(before, agent) not in self.evaluated for agent in self._eval_agents):
            return None
        ready, self.ready = self.ready, None
        return ready

    def pending(self) -> dict[str, int]:
        """``MODE/EPISODE/AGENT`` -> records held of each incomplete round (for the trainer's stats)."""
        return {f"{m}/{e}/{a}": len(b) for (m, e, a), b in self._pending.items()}
