"""Trial parameters: a :class:`~mtasp.trial.plan.TrialPlan` -> ``cogment.TrialParameters``.

Every trial names its services by explicit ``grpc://`` endpoints (no Directory): the
environment, each actor and the datalog (the trainer).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import cogment

from mtasp.config.algorithm import simulation_options
from mtasp.config.base import to_dict
from mtasp.config.run import RunConfig
from mtasp.learning.rewards import RewardTable
from mtasp.roles import learners as learner_roles
from mtasp.roles import teacher_name
from mtasp.sdk.model_sync import Announcement, model_id
from mtasp.spec import cog_settings, pb
from mtasp.tasks.base import TaskSpec
from mtasp.trial import codec
from mtasp.trial.plan import TrialPlan
from mtasp.trial.turn import TurnConfig

ENVIRONMENT_NAME = "env"
CLIENT_ENDPOINT = "cogment://client"
INTERN_PROPERTY = "intern"  # trial property: set to CLIENT_ENDPOINT when the trial has a client intern slot


@dataclass(frozen=True)
class Endpoints:
    """Where the trial's services are (``grpc://host:port`` each)."""

    orchestrator: str
    model_registry: str
    environment: str
    actors: str
    datalog: str


def trial_parameters(plan: TrialPlan, config: RunConfig, spec: TaskSpec, run_id: str, endpoints: Endpoints,
                     announcement: Announcement, intern_client: bool = False) -> cogment.TrialParameters:
    """The full parameters of one trial; actors wait for the weights ``announcement`` names.

    ``intern_client`` adds the optional ``cogment://client`` slot of a live intern to a
    training trial (``mtasp intern``; the trial's ``intern`` property says so).
    """
    c = config.curriculum
    train = plan.mode == "train"
    learners = learner_roles(train and c.train_intern)
    turn = TurnConfig(mode=plan.mode, seed=plan.seed, teacher_steps=c.teacher_steps,
                      student_steps=c.student_steps, learners=learners,
                      rewards=RewardTable.from_config(c, spec), teacher_index=max(plan.teacher_index, 0),
                      given_start_state=plan.start_state, given_goal=plan.goal)
    actors = []
    if train:
        actors.append(_actor(plan, config, run_id, endpoints, announcement, "teacher",
                             teacher_name(plan.teacher_index)))
    actors += [_actor(plan, config, run_id, endpoints, announcement, role, role if train else plan.agent)
               for role in learners]
    properties = {"run_id": run_id, "mode": plan.mode, "episode": str(plan.episode)}
    if intern_client and train and "intern" not in learners:
        actors.append(_intern_client(plan, config, run_id, endpoints, announcement))
        properties[INTERN_PROPERTY] = CLIENT_ENDPOINT
    trial = pb.TrialConfig(run_id=run_id, episode=plan.episode, mode=codec.MODE_TO_PB[plan.mode],
                           trial_index=plan.index, episode_trials=plan.episode_trials, agent=plan.agent)
    return cogment.TrialParameters(
        cog_settings,
        properties=properties,
        environment_name=ENVIRONMENT_NAME, environment_endpoint=endpoints.environment,
        environment_implementation="turn",
        environment_config=codec.encode_env_config(config.task, turn, trial, _task_options_json(config)),
        datalog_endpoint=endpoints.datalog,
        max_steps=c.teacher_steps + 2 * c.student_steps + 2,
        max_inactivity=config.launcher.max_inactivity_s,
        actors=actors,
    )


def _actor(plan: TrialPlan, config: RunConfig, run_id: str, endpoints: Endpoints, announcement: Announcement,
           role: str, agent: str) -> cogment.ActorParameters:
    """The actor in ``role``'s seat, playing ``agent``'s model (the intern may sit in the student's seat)."""
    actor_config = pb.ActorConfig(
        run_id=run_id, task=config.task, task_options_json=_task_options_json(config),
        model_id=model_id(run_id, agent),
        teacher_index=plan.teacher_index, deterministic=plan.mode == "eval",
        exploration_sigma=config.td3.exploration_sigma, seed=plan.actor_seed(config.seed, role),
        min_policy_version=announcement.versions.get(agent, 0),
        network_json=json.dumps(to_dict(config.network)), role=agent.split("/")[0],
    )
    return cogment.ActorParameters(cog_settings, class_name=role, name=role, endpoint=endpoints.actors,
                                   implementation=role, config=actor_config)


def _task_options_json(config: RunConfig) -> str:
    """The run's simulation settings as the task constructor options every trial's simulator takes."""
    return json.dumps(simulation_options(config.simulation), sort_keys=True)


def _intern_client(plan: TrialPlan, config: RunConfig, run_id: str, endpoints: Endpoints,
                   announcement: Announcement) -> cogment.ActorParameters:
    """The live intern's seat: optional, joined by a client actor within ``intern_join_timeout_s``."""
    params = _actor(plan, config, run_id, endpoints, announcement, "intern", "intern")
    params.endpoint = CLIENT_ENDPOINT
    params.optional = True
    params.initial_connection_timeout = config.launcher.intern_join_timeout_s
    return params
