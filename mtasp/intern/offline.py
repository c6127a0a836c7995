"""The offline intern: a fresh student trained, with no teachers, on an earlier run's goals.

``mtasp train --from-goals RUN_DIR [--run-dir NEW]`` writes a run whose config has
``offline.goals`` = ``RUN_DIR/goals.jsonl`` (or the archive ``goals.jsonl.gz``: RUN_DIR may be
a grid cell's committed result folder) and ``curriculum.mode`` = ``none``. Its training
trials are offline trials (:mod:`mtasp.trial.turn`): each restores a recorded s0 bit for bit and
sets the recorded goal, and the new student attempts it. Episode ``e`` of the new run
plays the valid goals of the ``e``-th recorded episode that has any, in recorded order
(trial order within the episode); invalid goals are skipped, as the student skipped them.
Evaluation runs as usual, on the same random goals as the source run (same seed).
"""

from __future__ import annotations

import dataclasses
from itertools import groupby
from pathlib import Path

from mtasp.config.base import ConfigError, apply_overrides, from_dict, parse_override, read_file, to_dict
from mtasp.config.run import RunConfig, load_run_config
from mtasp.errors import UserError
from mtasp.run.goal_dataset import FILE_NAME, GoalRecord, dataset_in, read_goal_dataset
from mtasp.seeding import derive_seed
from mtasp.trial.plan import TrialPlan


def recorded_episodes(records: list[GoalRecord]) -> list[list[GoalRecord]]:
    """The valid goals per recorded episode, in recorded order; episodes without one are left out."""
    valid = sorted((r for r in records if r.valid), key=lambda r: (r.episode, r.trial))
    return [list(group) for _, group in groupby(valid, key=lambda r: r.episode)]


def load_recorded_goals(config: RunConfig) -> list[list[GoalRecord]]:
    """The episodes of recorded goals of ``config.offline.goals``; a :class:`UserError` names a bad file."""
    path = Path(config.offline.goals)
    records = read_goal_dataset(path)
    other = next((r for r in records if r.start_state.task != config.task), None)
    if other is not None:
        raise UserError(f"{path}: goals of task '{other.start_state.task}' (trial {other.trial}), "
                        f"but this run trains '{config.task}'")
    episodes = recorded_episodes(records)
    if not episodes:
        raise UserError(f"{path}: no valid goal to train on ({len(records)} records)")
    return episodes


def recorded_goal_trials(config: RunConfig, run_id: str, episode: int,
                  episodes: list[list[GoalRecord]]) -> list[TrialPlan]:
    """Episode ``episode``'s offline trials: one per recorded valid goal, in recorded order."""
    goals = episodes[episode]
    return [TrialPlan(trial_id=f"{run_id}-p{episode:05d}-{i:04d}", mode="offline", episode=episode, index=i,
                      episode_trials=len(goals), seed=derive_seed(config.seed, "offline-trials", episode, i),
                      start_state=record.start_state, goal=record.goal)
            for i, record in enumerate(goals)]


def source_config(source: Path) -> RunConfig:
    """The config of the run whose recorded goals are trained on (the default config of the new run)."""
    if not (source / "config.yaml").is_file():
        raise UserError(f"--from-goals {source}: not a run folder (no config.yaml)")
    try:
        return from_dict(RunConfig, read_file(source / "config.yaml"))
    except ConfigError as error:
        raise UserError(f"--from-goals {source}/config.yaml: {error}") from None


def offline_config(config: RunConfig, source: Path, episodes: int | None = None) -> RunConfig:
    """``config`` turned into an offline run of ``source``'s goal dataset (checked now, not later).

    No teachers (``curriculum.mode`` = ``none``), no trained intern, one episode per recorded
    episode, or only the first ``episodes`` of them; the goal file must exist, hold records of
    ``config.task`` and some valid goal, and at least ``episodes`` episodes that have one.
    """
    goals = dataset_in(source)
    if goals is None:
        raise UserError(f"--from-goals {source}: no goal dataset ({(source / FILE_NAME).resolve()} "
                        "does not exist, nor its archive .gz)")
    goals = goals.resolve()
    curriculum = dataclasses.replace(config.curriculum, mode="none", train_intern=False)
    offline = dataclasses.replace(config, curriculum=curriculum,
                                  offline=dataclasses.replace(config.offline, goals=str(goals)))
    recorded = len(load_recorded_goals(offline))
    if episodes is not None and episodes > recorded:
        raise UserError(f"curriculum.episodes: {episodes} asked for, but {goals} holds {recorded} "
                        "episodes with a valid goal")
    return dataclasses.replace(offline, curriculum=dataclasses.replace(
        curriculum, episodes=recorded if episodes is None else episodes))


def offline_run_config(source: Path, preset: str | None, config_file: str | None,
                       overrides: list[str]) -> RunConfig:
    """The config of ``mtasp train --from-goals SOURCE``: SOURCE's own config (services aside),
    or the given preset/file, then the ``--set`` overrides, made offline (:func:`offline_config`).
    It trains on every recorded episode, or on the first K of them with ``curriculum.episodes=K``
    among the overrides (the source's own ``curriculum.episodes`` is not a request)."""
    source = Path(source)
    if preset or config_file:
        base = load_run_config(preset, config_file, overrides)
    else:
        data = to_dict(source_config(source))
        data.pop("services", None)  # the new run starts its own
        base = from_dict(RunConfig, apply_overrides(data, overrides))
    asked = any(parse_override(text)[0] == ["curriculum", "episodes"] for text in overrides)
    return offline_config(base, source, base.curriculum.episodes if asked else None)


def default_run_dir(source: Path) -> Path:
    """Where ``--from-goals SOURCE`` writes without ``--run-dir``: ``SOURCE-offline`` next to it."""
    source = Path(source).resolve()
    return source.with_name(f"{source.name}-offline")
