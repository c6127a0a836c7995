"""A trial's parameters: every simulator and actor of a trial takes the run's simulation settings."""

from __future__ import annotations

import json

from mtasp.app.orchestrator.trials import Endpoints, trial_parameters

from mtasp.config.run import load_run_config
from mtasp.sdk.model_sync import Announcement
from mtasp.tasks.catalog import task_spec
from mtasp.tasks.pool import TaskPool
from mtasp.trial.plan import training_trials

ENDPOINTS = Endpoints(*(f"grpc://127.0.0.1:{port}" for port in range(9000, 9005)))


def _options(preset: str, overrides: list[str]) -> tuple[dict, list[dict], object]:
    config = load_run_config(preset, overrides=["curriculum.train_intern=true", *overrides])
    plan = training_trials(config, "r1", 0)[0]
    params = trial_parameters(plan, config, task_spec(config.task), "r1", ENDPOINTS, Announcement(0))
    actors = [json.loads(actor.config.task_options_json) for actor in params.actors]
    return json.loads(params.environment_config.task_options_json), actors, params


def test_a_trial_carries_the_runs_simulation_settings_to_its_environment_and_actors() -> None:
    environment, actors, params = _options("driving-racetrack", [])  # the preset's rigid walls
    assert environment == {"static_bodies": "rigid"}
    assert len(actors) == 3  # teacher, student, intern
    assert all(options == environment for options in actors)
    pool = TaskPool()
    try:  # what the environment service builds from them
        task = pool.acquire(params.environment_config.task, params.environment_config.task_options_json)
        assert task.config.static_bodies == "rigid"
    finally:
        pool.release(task, "", healthy=False)
        pool.close()


def test_a_default_trial_builds_its_tasks_as_before_the_settings_existed() -> None:
    multibody = ["simulation.static_bodies=multibody"]
    for preset, overrides in (("driving-block", []), ("driving-racetrack", multibody)):
        environment, actors, _ = _options(preset, overrides)
        assert environment == {}
        assert all(options == {} for options in actors)
