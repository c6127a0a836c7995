"""The live intern: a Cogment client actor that attaches to a running training run.

``mtasp intern --run RUN_DIR`` finds the run's endpoints in ``RUN_DIR/services.json``, takes
the lease (:mod:`mtasp.intern.lease`) so the launcher gives training trials an optional
``cogment://client`` intern slot, watches the orchestrator for PENDING trials of this run
that carry the slot (trial property ``intern``), and joins each one with
``context.join_trial(trial_id, endpoint, actor_name="intern")``.

In a trial it answers every tick (an idle action outside its phase) and plays the intern
phase: from s0, towards the teacher's goal, with its own latest policy and exploration
noise. It sees the teachers' goals, never their actions. It rebuilds its own attempt from
the observations with the trainer's :class:`~mtasp.trial.record.TrialRecorder` (its phase only)
and learns from it in this process with the learner's intern agent: the student's
architecture and RL loss, no BC, no demonstrations, ``student_updates_per_episode`` updates
per ``N * m`` attempts (the student's budget per goal).

Whenever the run writes an evaluation row, the intern scores its current policy in-process
on the same start states and goals (``mtasp.trial.plan.evaluation_seeds``) and adds a row to
``RUN_DIR/intern/eval.csv`` next to the student's rate; ``RUN_DIR/intern/plot.png`` draws both.
Its weights go to ``RUN_DIR/intern/checkpoint/`` (safetensors) after every update round, its
counters to ``stats.json``; an intern attached later resumes from that checkpoint (weights and
versions; its replay buffer starts empty) and appends to the same tables.

It stops, saving everything, when the run's orchestrator goes away (the run ended) or on
Ctrl-C; a trial it was playing goes on without it (the slot is optional: the environment
lets the intern leave the turn). A kill -9 loses at most one update round.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

import cogment
import grpc
import numpy as np
from cogment.actor import ActorSession

from mtasp.atomic import atomic_write, recover_directory, replace_directory, staging_dir
from mtasp.config.algorithm import MTASPConfig
from mtasp.config.base import ConfigError, from_dict, read_file
from mtasp.config.run import RunConfig
from mtasp.errors import UserError
from mtasp.intern.lease import INTERN_DIR, REFRESH_S, release_lease, write_lease
from mtasp.learning.learner import MTASPLearner
from mtasp.learning.policy import Policy
from mtasp.run.metrics import MetricsLog, read_table
from mtasp.run.plots import plot_run
from mtasp.sdk.context import Offload, check_reachable
from mtasp.sdk.model_sync import model_id
from mtasp.spec import pb
from mtasp.tasks.base import GoalTask, TaskObservation
from mtasp.tasks.catalog import task_spec
from mtasp.trial import codec
from mtasp.trial.record import RecordError, TrialRecorder
from mtasp.trial.rollout import Rollout
from mtasp.trial.turn import Role

log = logging.getLogger("mtasp.intern")
STATS_FILE = "stats.json"
CHECKPOINT_DIR = "checkpoint"
ROLE: Role = "intern"


@dataclass(frozen=True)
class InternRun:
    """The run an intern attaches to: its folder, config, id and endpoints."""

    run_dir: Path
    config: RunConfig
    run_id: str
    orchestrator: str
    model_registry: str

    @classmethod
    def open(cls, run_dir: Path, orchestrator: str | None = None,
             model_registry: str | None = None) -> InternRun:
        """Read ``run_dir``'s config, id and endpoints; a :class:`UserError` says what is missing."""
        run_dir = Path(run_dir)
        if not (run_dir / "config.yaml").is_file():
            raise UserError(f"no run at {run_dir} (no config.yaml): give the folder of a run "
                            "started with mtasp train")
        try:
            config = from_dict(RunConfig, read_file(run_dir / "config.yaml"))
            run_id = str(json.loads((run_dir / "run.json").read_text())["run_id"])
        except (ConfigError, OSError, ValueError, KeyError) as error:
            raise UserError(f"{run_dir} is not a readable run folder: {error}") from None
        if config.curriculum.train_intern:
            raise UserError(f"{run_dir}: this run trains its own intern (curriculum.train_intern); "
                            "a live intern attaches to runs without one")
        if config.offline.goals:
            raise UserError(f"{run_dir} is an offline run (offline.goals): it has no teachers' goals to "
                            "learn from")
        services = _services(run_dir) if not (orchestrator and model_registry) else {}
        return cls(run_dir, config, run_id, orchestrator or services.get("orchestrator", ""),
                   model_registry or services.get("model_registry", ""))

    @property
    def out_dir(self) -> Path:
        return self.run_dir / INTERN_DIR


def _services(run_dir: Path) -> dict[str, str]:
    path = run_dir / "services.json"
    try:
        return {name: entry["url"] for name, entry in json.loads(path.read_text()).items()}
    except OSError:
        raise UserError(f"{path} does not exist: the run has not started its services (or pass "
                        "--orchestrator and --model-registry)") from None
    except (ValueError, KeyError, TypeError, AttributeError) as error:
        raise UserError(f"{path}: not a services file ({error})") from None


def intern_config(config: RunConfig) -> MTASPConfig:
    """The learner config of an intern-only learner: no teachers; the intern agent trains."""
    curriculum = dataclasses.replace(config.curriculum, mode="none", train_intern=True)
    return dataclasses.replace(config.algorithm(), curriculum=curriculum)


@dataclass
class InternStats:
    """What the intern did; ``RUN_DIR/intern/stats.json``."""

    run_id: str = ""
    trials_joined: int = 0
    join_failures: int = 0
    trials_played: int = 0          # trials whose intern phase it played to the end
    first_episode: int = -1         # the run's episode of the first of those
    attempts: int = 0
    successes: int = 0
    transitions: int = 0            # in the intern's replay buffer
    updates: int = 0
    version: int = 0
    evaluations: int = 0
    errors: list[str] = field(default_factory=list)


class InternLearner:
    """The intern's learner and its acting policy; every learner call runs on one thread.

    Inference runs on a thread of its own (as in the actor service), so neither acting nor
    an update round blocks the event loop that answers the trials' ticks.
    """

    def __init__(self, run: InternRun) -> None:
        self.run = run
        self.spec = task_spec(run.config.task)
        self.learner = MTASPLearner(self.spec, intern_config(run.config))
        self.thread = Offload(1, "intern-learner")
        self.inference = Offload(1, "intern-infer")
        self.policy = self._policy()
        c = run.config.curriculum
        self.attempts_per_update = c.n_teachers * c.goals_per_teacher
        self.checkpoint = run.out_dir / CHECKPOINT_DIR
        self._since_update: list[bool] = []
        self._task: GoalTask | None = None

    def resume(self, directory: Path) -> bool:
        """Start from an earlier intern's saved weights in ``directory``, if any (buffers start empty)."""
        recover_directory(directory)  # a crash in mid-swap: the previous checkpoint comes back
        if not (directory / "learner.json").is_file():
            return False
        self.learner.load(directory)
        self.policy = self._policy()
        return True

    def _policy(self) -> Policy:
        policy = Policy(self.spec, ROLE, self.run.config.network)
        policy.load_bytes(self.learner.policy_bytes(ROLE))
        return policy

    def _observe(self, rollout: Rollout) -> dict[str, float] | None:
        """Store one attempt; after ``N * m`` of them, one episode's worth of updates, then saved.

        The save is part of the same job on the learner's one thread: no later attempt's
        stats can report this round's updates before its weights are on disk.
        """
        self.learner.observe(rollout)
        self._since_update.append(rollout.intern_success)
        if len(self._since_update) < self.attempts_per_update:
            return None
        successes, self._since_update = self._since_update, []
        losses = self.learner.update()
        self.policy = self._policy()  # swapped whole: trials in flight pick it up at their next step
        self._save(self.checkpoint)  # a kill -9 loses one round at most
        return {"intern_success": float(np.mean(successes)), "attempts": len(successes), **losses}

    async def act(self, observation: TaskObservation, sigma: float,
                  rng: np.random.Generator) -> tuple[np.ndarray, int]:
        """The current policy's action for ``observation`` (off the event loop), and its version."""
        policy = self.policy  # one policy for both: an update may swap it meanwhile
        return await self.inference(policy.act, observation, sigma, rng), policy.version

    async def observe(self, rollout: Rollout) -> dict[str, float] | None:
        return await self.thread(self._observe, rollout)

    def _evaluate(self) -> float:
        from mtasp.learning.loop import evaluate, task_options
        from mtasp.tasks.catalog import make_task
        from mtasp.trial.plan import evaluation_seeds

        if self._task is None:
            self._task = make_task(self.run.config.task, **task_options(self.run.config))
        task = self._task
        c = self.run.config.curriculum
        seeds = evaluation_seeds(self.run.config.algorithm())
        return evaluate(task, self.policy, c.eval_episodes, c.student_steps, seeds)

    async def evaluate(self) -> float:
        """The success rate of the current policy on the run's evaluation goals."""
        return await self.thread(self._evaluate)

    async def save(self, directory: Path) -> None:
        await self.thread(self._save, directory)

    def _save(self, directory: Path) -> None:
        """The learner under a temporary name, swapped in whole (:mod:`mtasp.atomic`): a crash keeps one."""
        staging = staging_dir(directory)
        self.learner.save(staging)
        replace_directory(staging, directory)

    def close(self) -> None:
        if self._task is not None:
            self._task.close()
        self.inference.close()
        self.thread.close()


class LiveIntern:
    """Attaches to ``run``: joins its trials, learns, evaluates; :meth:`run` until the run ends."""

    def __init__(self, run: InternRun) -> None:
        self.run = run
        self.stats = InternStats(run_id=run.run_id)
        self.learner = InternLearner(run)
        self.metrics = MetricsLog(run.out_dir, tensorboard=False)
        if self.learner.resume(self.learner.checkpoint):  # an intern attached before: go on from it
            log.info("resumed from %s (intern version %d)", self.learner.checkpoint,
                     self.learner.policy.version)
            for table in ("metrics", "eval"):
                self.metrics.rows[table] = [dict(row) for row in read_table(run.out_dir, table)]
        self._joins: set[asyncio.Task] = set()
        self._joined: set[str] = set()
        self._eval_rows_seen = 0
        self._update_rounds = len(self.metrics.rows["metrics"])
        self._started = time.perf_counter()

    # ------------------------------------------------------------------ lifecycle

    async def run_until_done(self) -> InternStats:
        run = self.run
        await check_reachable(run.orchestrator, "run's orchestrator")
        await check_reachable(run.model_registry, "run's model registry")
        context = cogment.Context(user_id="mtasp-intern", cog_settings=_cog_settings())
        registry = await context.get_model_registry_v2(cogment.Endpoint(run.model_registry))
        if await registry.get_model_info(model_id(run.run_id, "student")) is None:
            raise UserError(f"the model registry at {run.model_registry} has no model of run {run.run_id}: "
                            "is this run's trainer running?")
        context.register_actor(impl=self.impl, impl_name=ROLE, actor_classes=[ROLE])
        controller = context.get_controller(cogment.Endpoint(run.orchestrator))
        run.out_dir.mkdir(parents=True, exist_ok=True)
        self._eval_rows_seen = len(_student_evals(run.run_dir))
        # Built now, while the first trials are found (their first one imports torch._dynamo,
        # a second or more), rather than in the first update round (TD3.optimizers).
        warm_up = asyncio.ensure_future(self.learner.thread(self.learner.learner.build_optimizers))
        watch = asyncio.create_task(self._watch(context, controller))
        try:
            await self.hold_lease(watch)
            log.info("the run's orchestrator went away: the run is over")
        finally:
            watch.cancel()
            for task in list(self._joins):
                task.cancel()
            await asyncio.gather(watch, warm_up, *self._joins, return_exceptions=True)
            await self._finish()
        return self.stats

    async def hold_lease(self, watch: asyncio.Future) -> None:
        """Refresh the lease (and score new evaluation rounds) until ``watch`` ends; then release it.

        The lease file is written on a worker thread, so a slow disk never delays a tick.
        """
        run = self.run
        try:
            while not watch.done():
                await asyncio.to_thread(write_lease, run.run_dir, run.run_id)
                await self._evaluate_new_rows()
                await asyncio.wait({watch}, timeout=REFRESH_S)
        finally:
            await asyncio.to_thread(release_lease, run.run_dir)

    async def _finish(self) -> None:
        """Score the run's last evaluation round if not done yet; save weights, stats, plot."""
        try:
            await self._evaluate_new_rows()
            await self.learner.save(self.learner.checkpoint)
            self._write_stats()
            if self.metrics.rows["eval"]:
                await self.learner.thread(plot_run, self.run.out_dir)
        finally:
            self.metrics.close()
            self.learner.close()

    # ------------------------------------------------------------------ finding and joining trials

    async def _watch(self, context: cogment.Context, controller: cogment.Controller) -> None:
        endpoint = cogment.Endpoint(self.run.orchestrator)
        try:
            async for info in controller.watch_trials(trial_state_filters=[cogment.TrialState.PENDING],
                                                      full_info=True):
                properties = dict(info.properties or {})
                if (properties.get("run_id") != self.run.run_id or properties.get("intern") != "cogment://client"
                        or info.trial_id in self._joined):
                    continue
                self._joined.add(info.trial_id)
                task = asyncio.create_task(self._join(context, endpoint, info.trial_id))
                self._joins.add(task)
                task.add_done_callback(self._joins.discard)
        except (grpc.aio.AioRpcError, cogment.CogmentError) as error:
            log.info("lost the orchestrator: %s", error)

    async def _join(self, context: cogment.Context, endpoint: cogment.Endpoint, trial_id: str) -> None:
        try:
            await context.join_trial(trial_id, endpoint, actor_name=ROLE)
        except asyncio.CancelledError:
            raise
        except Exception as error:  # noqa: BLE001 - a trial we could not join: the next one will do
            self.stats.join_failures += 1
            log.warning("could not join trial %s: %s", trial_id, error)

    # ------------------------------------------------------------------ one trial

    async def impl(self, session: ActorSession) -> None:
        """Play one trial: idle outside the intern phase, act with the latest policy in it."""
        config: pb.ActorConfig = session.config
        session.start()
        self.stats.trials_joined += 1
        spec = self.learner.spec
        rng = np.random.default_rng(config.seed)
        sigma = float(config.exploration_sigma)
        recorder = TrialRecorder(session.get_trial_id(), spec, pb.TrialConfig(mode=pb.MODE_TRAIN), (ROLE,))
        async for event in session.all_events():
            if event.observation is None:
                continue
            message: pb.Observation = event.observation.observation
            actions: dict[str, pb.Action] = {}
            if event.type == cogment.EventType.ACTIVE:
                if codec.message_role(message) == ROLE:
                    values, version = await self.learner.act(codec.decode_observation(message, spec),
                                                             sigma, rng)
                    actions[ROLE] = codec.encode_action(values, version)
                session.do_action(actions.get(ROLE, codec.idle_action()))
            recorder.add(message, actions)
        await self._learn(recorder)

    async def _learn(self, recorder: TrialRecorder) -> None:
        try:
            record = recorder.finish()
        except RecordError as error:
            self.stats.errors.append(str(error))
            log.error("%s", error)
            return
        if record.rollout is None or record.rollout.intern is None:
            return  # an invalid goal, or a trial that failed: nothing to learn
        if self.stats.trials_played == 0:
            self.stats.first_episode = record.rollout.episode
        self.stats.trials_played += 1
        self.stats.attempts += 1
        self.stats.successes += int(record.rollout.intern_success)
        result = await self.learner.observe(record.rollout)
        learner = self.learner.learner
        self.stats.transitions = len(learner.agents[ROLE].buffer)
        self.stats.updates = learner.counters[f"{ROLE}_updates"]
        self.stats.version = learner.agents[ROLE].version
        if result is not None:
            self._update_rounds += 1
            self.metrics.add("metrics", {"episode": self._update_rounds, **result,
                                         "transitions": self.stats.transitions,
                                         "wall_s": time.perf_counter() - self._started})
        self._write_stats()

    # ------------------------------------------------------------------ evaluation and files

    async def _evaluate_new_rows(self) -> None:
        """One intern evaluation per student evaluation the run wrote since the last look."""
        rows = _student_evals(self.run.run_dir)
        for row in rows[self._eval_rows_seen:]:
            rate = await self.learner.evaluate()
            self.stats.evaluations += 1
            self.metrics.add("eval", {
                "episode": int(row["episode"]), "success_rate": float(row["success_rate"]),
                "intern_success_rate": rate, "intern_version": self.learner.policy.version,
                "intern_attempts": self.stats.attempts, "wall_s": time.perf_counter() - self._started})
            log.info("after %s episodes: intern %.2f, student %.2f on the run's evaluation goals",
                     row["episode"], rate, float(row["success_rate"]))
        self._eval_rows_seen = len(rows)
        if rows and self.metrics.rows["eval"]:
            await self.learner.thread(plot_run, self.run.out_dir)  # off the loop: ticks keep flowing

    def _write_stats(self) -> None:
        data = dataclasses.asdict(self.stats)
        text = json.dumps(data, indent=2) + "\n"
        atomic_write(self.run.out_dir / STATS_FILE, text.encode(), durable=False)


def _student_evals(run_dir: Path) -> list[dict[str, str]]:
    return [row for row in read_table(run_dir, "eval") if row.get("success_rate", "") != ""]


def _cog_settings() -> ModuleType:
    from mtasp.spec import cog_settings

    return cog_settings
