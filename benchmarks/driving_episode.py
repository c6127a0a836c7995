"""A driving episode of Algorithm 1 in process: the old preset, the validated one, and today's loop.

An episode is N * m training turns (teacher phase, then the student's attempt) followed by
the learner's updates. For each variant this plays ``--episodes`` episodes with the in-process
actors (the same TurnMachine as the Cogment environment) and reports, per episode after the
first (which only fills the buffers): environment steps (teacher, student), updates (student,
teachers), and the wall time of the rollouts and of the updates. Variants run interleaved, one
episode each in turn, so machine load hits them alike.

* ``before``: the presets as issue 12 found them (100 teacher and 100 student steps, discount
  0.98), played as then: rollouts one after another (``collect_rollout``), agents updated one by one;
* ``validated``: the validated horizons (chosen from the oracle, ``benchmarks/driving_oracle.py``),
  played the same way;
* ``affordable``: the validated preset as ``mtasp local`` plays it now: the episode's rollouts in
  lockstep, one batched forward pass per role per step (``mtasp.learning.rollouts``), and the
  agents of one architecture updated as one stacked computation (``mtasp.learning.stacked``);
* ``vector-only``: ``affordable`` with ``network.map_encoder=none``: the networks see the state
  vector (and goal) alone, the buffers keep no maps, and the simulators skip drawing the map
  (``loop.task_options``). Its students learn differently, so read its costs per environment
  step and per update;
* ``rigid``: ``vector-only`` with ``simulation.static_bodies=rigid`` (the racetrack preset's now;
  every other variant pins ``multibody``): the ground, walls and obstacles as static rigid bodies,
  which PyBullet's multibody solver skips. Contacts differ from
  the default's in the last bits, so read its costs per environment step too.

``--variants`` picks some (``vector-only,rigid`` measures the last lever alone); the ratios need
their pairs.

Usage: ``python benchmarks/driving_episode.py [--task driving-block] [--episodes 3] [--variants A,B]
[--json FILE]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

from common import write_json

from mtasp.config.run import load_run_config
from mtasp.learning.learner import MTASPLearner
from mtasp.learning.loop import _Actors, _lane_tasks, _play_episode, collect_rollout, task_options
from mtasp.learning.policy import Policy
from mtasp.roles import teacher_name
from mtasp.seeding import derive_seed, generator
from mtasp.tasks.catalog import make_task

BEFORE = ["curriculum.teacher_steps=100", "curriculum.student_steps=100", "td3.discount=0.98"]
BEFORE_RACETRACK = ["curriculum.teacher_steps=150", "curriculum.student_steps=150", "td3.discount=0.98"]
ONE_BY_ONE = ["lockstep_rollouts=false", "stack_updates=false"]   # the loop as issue 12 found it
MULTIBODY = ["simulation.static_bodies=multibody"]  # every variant but the last, as they were measured
VECTOR_ONLY = ["network.map_encoder=none", *MULTIBODY]
RIGID = ["network.map_encoder=none", "simulation.static_bodies=rigid"]
VARIANTS = ("before", "validated", "affordable", "vector-only", "rigid")


class Variant:
    """One preset variant's task, learner and in-process actors."""

    def __init__(self, name: str, preset: str, overrides: list[str]) -> None:
        self.name, self.overrides = name, overrides
        self.config = load_run_config(preset, None, overrides).algorithm()
        options = task_options(self.config)  # vector-only: simulators that skip drawing the map
        self.task = make_task(self.config.task, **options)
        self.learner = MTASPLearner(self.task.spec, self.config, success_fn=self.task.is_success)
        self.policies = {n: Policy(self.task.spec, a.role, self.config.network)
                         for n, a in self.learner.agents.items()}
        self.rng = generator(self.config.seed, "in-process-play")
        self.rows: list[dict] = []
        # lockstep: the loop's own actors, one simulator per rollout (none: one after another)
        lanes = _lane_tasks(self.config, lambda: make_task(self.config.task, **options), None)
        self.actors = _Actors(self.learner, lanes) if lanes else None

    def episode(self, index: int) -> dict:
        c, counters = self.config.curriculum, self.learner.counters
        before = dict(counters)
        start = time.perf_counter()
        self._play(index)
        rollouts_s = time.perf_counter() - start
        start = time.perf_counter()
        self.learner.update()
        updates_s = time.perf_counter() - start

        def delta(key: str) -> int:
            return counters[key] - before.get(key, 0)

        teacher_updates = sum(delta(f"{teacher_name(k)}_updates") for k in range(c.n_teachers))
        return {"teacher_env_steps": delta("teacher_env_steps"),
                "student_env_steps": delta("student_env_steps"),
                "student_updates": delta("student_updates"), "teacher_updates": teacher_updates,
                "rollouts_s": rollouts_s, "updates_s": updates_s, "episode_s": rollouts_s + updates_s}

    def _play(self, index: int) -> None:
        """The episode's N * m turns, observed by the learner."""
        if self.actors is not None:
            self.actors.sync()
            _play_episode(self.task, self.actors, self.config, index, self.rng, [])
            return
        for name, policy in self.policies.items():
            policy.load_bytes(self.learner.policy_bytes(name))
        c = self.config.curriculum
        for i in range(c.n_teachers * c.goals_per_teacher):
            k = i // c.goals_per_teacher
            seed = derive_seed(self.config.seed, "train-trials", index, i)
            sigma = self.config.td3.exploration_sigma
            rollout = collect_rollout(self.task, self.policies[teacher_name(k)], self.policies["student"], c,
                                      seed=seed, rng=self.rng, explore_sigma=sigma, teacher_index=k,
                                      episode=index)
            self.learner.observe(rollout)

    def summary(self) -> dict:
        c = self.config.curriculum
        rows = self.rows[1:] or self.rows  # the first episode fills the buffers
        median = {key: statistics.median(row[key] for row in rows) for key in rows[0]}
        return {"overrides": self.overrides, "lockstep_rollouts": self.config.lockstep_rollouts,
                "stack_updates": self.config.stack_updates, "teacher_steps": c.teacher_steps,
                "student_steps": c.student_steps,
                "discount": self.config.td3.discount, "goals_per_episode": c.n_teachers * c.goals_per_teacher,
                "episodes_measured": len(rows), "median_per_episode": median,
                "env_steps_per_s_in_rollouts": (median["teacher_env_steps"] + median["student_env_steps"])
                / median["rollouts_s"],
                "hours_per_8000_episodes": median["episode_s"] * 8000 / 3600}


def _per_unit_ratios(slow: dict, fast: dict) -> dict:
    """How many times ``fast`` is cheaper per rollout step and per update (their episodes differ)."""
    def per_step(summary: dict) -> float:
        m = summary["median_per_episode"]
        return m["rollouts_s"] / (m["teacher_env_steps"] + m["student_env_steps"])

    def per_update(summary: dict) -> float:
        m = summary["median_per_episode"]
        return m["updates_s"] / (m["teacher_updates"] + m["student_updates"])

    return {"rollout_s_per_env_step": per_step(slow) / per_step(fast),
            "updates_s_per_update": per_update(slow) / per_update(fast)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="driving-block", choices=["driving-block", "driving-racetrack"])
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--variants", default=",".join(VARIANTS), help=f"some of {', '.join(VARIANTS)}")
    parser.add_argument("--json", help="write the results to this file")
    args = parser.parse_args()
    before = BEFORE if args.task == "driving-block" else BEFORE_RACETRACK
    overrides = {"before": [*before, *ONE_BY_ONE, *MULTIBODY], "validated": [*ONE_BY_ONE, *MULTIBODY],
                 "affordable": MULTIBODY, "vector-only": VECTOR_ONLY, "rigid": RIGID}
    names = args.variants.split(",")
    unknown = sorted(set(names) - set(VARIANTS))
    if unknown:
        parser.error(f"--variants: unknown {unknown}; known: {', '.join(VARIANTS)}")
    variants = [Variant(name, args.task, overrides[name]) for name in VARIANTS if name in names]
    for index in range(args.episodes):
        for variant in variants:
            variant.rows.append(variant.episode(index))
    report = {"task": args.task, "variants": {v.name: v.summary() for v in variants}}
    _add_ratios(report)
    for name, summary in report["variants"].items():
        m = summary["median_per_episode"]
        print(f"{name:11s} env steps {m['teacher_env_steps'] + m['student_env_steps']:6.0f}  "
              f"updates {m['student_updates'] + m['teacher_updates']:4.0f}  "
              f"rollouts {m['rollouts_s']:6.2f} s  "
              f"updates {m['updates_s']:6.2f} s  8k episodes {summary['hours_per_8000_episodes']:5.1f} h")
    for key in ("affordable_over_vector_only", "vector_only_over_rigid"):
        if key in report:
            ratios = report[key]
            print(f"{key}: {ratios['rollout_s_per_env_step']:.2f}x cheaper per rollout step, "
                  f"{ratios['updates_s_per_update']:.2f}x per update")
    write_json(args.json, report)


def _add_ratios(report: dict) -> None:
    """The side-by-side ratios whose variants both ran."""
    runs = report["variants"]

    def wall(name: str) -> float:
        return runs[name]["median_per_episode"]["episode_s"]

    if {"before", "validated"} <= set(runs):
        report["validated_over_before_wall"] = wall("validated") / wall("before")
    if {"validated", "affordable"} <= set(runs):  # what lockstep + stacking save per episode
        report["validated_over_affordable_wall"] = wall("validated") / wall("affordable")
    if {"affordable", "vector-only"} <= set(runs):
        report["affordable_over_vector_only"] = _per_unit_ratios(runs["affordable"], runs["vector-only"])
    if {"vector-only", "rigid"} <= set(runs):
        report["vector_only_over_rigid"] = _per_unit_ratios(runs["vector-only"], runs["rigid"])


if __name__ == "__main__":
    main()
