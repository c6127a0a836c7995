"""The library without the command line: one import for the calls ``docs/api.md`` shows.

* :func:`make_task` / :func:`task_spec`: a goal task by name (``mtasp.tasks.catalog``);
* :func:`load_run_config`: a config from a preset, a file and ``KEY=VALUE`` overrides, validated;
* :func:`run_algorithm1`: Algorithm 1 in this process (``mtasp.learning.loop``);
* :func:`load_policy`: a trained agent's :class:`~mtasp.learning.policy.Policy` from a run folder
  (``mtasp train`` or ``mtasp local``), and :func:`gym_observation` to act with it on a
  ``gymnasium`` observation dict (``gym.make("MTASP/DrivingBlock-v0")``).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from mtasp.config.base import from_dict, read_file
from mtasp.config.run import RunConfig, load_run_config, preset_names
from mtasp.errors import UserError
from mtasp.learning.loop import RunResult, run_algorithm1
from mtasp.learning.policy import Policy
from mtasp.tasks.base import TaskObservation
from mtasp.tasks.catalog import make_task, task_spec

CHECKPOINT_DIR = "checkpoint"

__all__ = ["Policy", "RunConfig", "RunResult", "gym_observation", "load_policy", "load_run_config",
           "make_task", "preset_names", "run_algorithm1", "task_spec"]


def load_policy(run_dir: str | Path, agent: str = "student") -> Policy:
    """The saved policy of ``agent`` (``student``, ``intern``, ``teacher-K``) in a finished run folder."""
    from mtasp.learning.learner import MTASPLearner

    run_dir = Path(run_dir)
    if not (run_dir / "config.yaml").is_file():
        raise UserError(f"{run_dir} is not a run folder (no config.yaml)")
    if not (run_dir / CHECKPOINT_DIR / "learner.json").is_file():
        raise UserError(f"{run_dir} has no saved weights ({CHECKPOINT_DIR}/): did the run finish?")
    config = from_dict(RunConfig, read_file(run_dir / "config.yaml"))
    spec = task_spec(config.task)
    learner = MTASPLearner(spec, config.algorithm())
    if agent not in learner.agents:
        raise UserError(f"{run_dir} has no agent '{agent}'; its agents: {', '.join(learner.agents)}")
    learner.load(run_dir / CHECKPOINT_DIR)
    policy = Policy(spec, learner.agents[agent].role, config.network)
    policy.load_bytes(learner.policy_bytes(agent))
    return policy


def gym_observation(observation: Mapping[str, np.ndarray]) -> TaskObservation:
    """A ``GoalTaskEnv`` observation dict as the :class:`TaskObservation` a :class:`Policy` acts on."""
    return TaskObservation(vector=np.asarray(observation["observation"]),
                           achieved_goal=np.asarray(observation["achieved_goal"]),
                           desired_goal=np.asarray(observation["desired_goal"]),
                           occupancy_map=observation.get("occupancy_map"))
