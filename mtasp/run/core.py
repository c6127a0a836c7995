"""The trainer's logic, without Cogment: trial records in; updates, weights, metrics, goals out.

:class:`TrainerCore` receives every finished trial as a :class:`~mtasp.trial.record.TrialRecord`
(the trainer service builds them from datalog samples) and runs Algorithm 1's learning side:

* a training trial's teacher goal goes to the goal dataset at once (crash-safe);
* once all ``N * m`` trials of episode ``e`` are in (:class:`~mtasp.run.gating.EpisodeGate`
  says when), their rollouts go to the
  :class:`~mtasp.learning.learner.MTASPLearner` in trial order (so the replay buffers' contents do
  not depend on arrival order), the TD3 and BC updates run on a worker thread, one row
  goes to ``metrics.csv``, and every agent's weights are published with an
  :class:`~mtasp.sdk.model_sync.Announcement` for episode ``e + 1``;
* once all trials of an evaluation round are in, one row goes to ``eval.csv``;
* actors report the policy version of every action; its lag behind the weights last
  *published* (not the learner's live versions, which an update bumps before publishing)
  goes to ``metrics.csv``;
* a failed trial is announced at once (the launcher stops the run with its error);
* a lost trial (hard-ended by the orchestrator: a service went away) is reported in the
  trial report (:mod:`mtasp.trial.reports`) for the launcher to retry;
* before an episode's weights are published, everything is checkpointed
  (:mod:`mtasp.run.checkpoint`); with ``resume`` the core starts from that checkpoint
  (:mod:`mtasp.run.resume`, docs/crash-safety.md).

The trainer is also the trials' datalog server, so nothing here blocks its event loop: the
learner runs on one worker thread, and every file write (the goal dataset's fsync per trial,
the metrics tables and TensorBoard, the stats and the plot) on another, in order.

Publishing goes through the ``publish`` callable, so tests can run the core with a fake.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections import Counter, defaultdict
from collections.abc import Awaitable, Callable, Mapping
from pathlib import Path

import numpy as np

from mtasp.atomic import atomic_write
from mtasp.config.algorithm import simulation_options
from mtasp.config.base import to_dict
from mtasp.config.run import RunConfig
from mtasp.learning.learner import MTASPLearner
from mtasp.roles import Role, learners, teacher_name
from mtasp.run.checkpoint import DIR_NAME, TrainerState, load_checkpoint, save_checkpoint
from mtasp.run.figures import GoalFigures
from mtasp.run.gating import EpisodeGate, TrainedEpisode
from mtasp.run.goal_dataset import FILE_NAME as GOALS_FILE
from mtasp.run.goal_dataset import GoalDatasetWriter, GoalRecord
from mtasp.run.metrics import MetricsLog, budget_axes
from mtasp.run.plots import PLOT_FILE, import_plotting, plot_run
from mtasp.run.resume import cut_goal_dataset, plan_resume
from mtasp.run.tracking import open_tracker
from mtasp.sdk.context import Offload
from mtasp.sdk.model_sync import Announcement
from mtasp.tasks.base import GoalTask
from mtasp.tasks.catalog import make_task
from mtasp.trial.record import TrialRecord
from mtasp.trial.reports import LostTrial, TrialReport
from mtasp.trial.rollout import Rollout

log = logging.getLogger("mtasp.trainer")
Publish = Callable[[Mapping[str, bytes], Announcement], Awaitable[None]]
Report = Callable[[TrialReport], Awaitable[None]]
STATS_FILE = "trainer_stats.json"
CHECKPOINT_DIR = DIR_NAME
CLOSE_WAIT_S = 120.0  # how long close() lets an episode's updates finish


class TrainerCore:
    """One run's learner and bookkeeping. All methods run on one event loop; blocking work is offloaded."""

    def __init__(self, config: RunConfig, run_dir: str | Path, publish: Publish,
                 task: GoalTask | None = None, tensorboard: bool = True, report: Report | None = None,
                 resume: bool = False, run_id: str = "") -> None:
        self.config = config
        self.run_dir = Path(run_dir)
        self.publish = publish
        self.report = report
        # Resuming: check the run folder against its checkpoint before anything is written to it.
        point = plan_resume(self.run_dir, config) if resume else None
        self.task = make_task(config.task, **simulation_options(config.simulation)) if task is None else task
        self.learner = MTASPLearner(self.task.spec, config.algorithm(), success_fn=self.task.is_success)
        # The phases this trainer learns from; a client intern's (docs/interns.md) are its own business.
        self.trained_roles: tuple[Role, ...] = ("teacher", *learners(config.curriculum.train_intern))
        restored = load_checkpoint(self.run_dir, self.learner) if point and point.has_checkpoint else None
        state = restored or TrainerState()
        if point is not None:
            cut_goal_dataset(self.run_dir / GOALS_FILE, state)
        self.goals = GoalDatasetWriter(self.run_dir / GOALS_FILE)
        self.tracker = open_tracker(config.tracking, self.run_dir, run_id or self.run_dir.name,
                                    to_dict(config))
        self.metrics = MetricsLog(self.run_dir, tensorboard=tensorboard, tracker=self.tracker,
                                  purge_step=state.episode + 1 if point is not None else None)
        self.figures = (GoalFigures(self.task, self.run_dir, lambda: self.metrics.writer,
                                   config.figures.recent_goals)
                        if config.figures.every else None)
        self._eval_rounds, self._drawn_episode = 0, -1
        self._eval_goals: tuple[np.ndarray, np.ndarray] | None = None  # the last round's goals, outcomes
        self.stats: Counter[str] = Counter()
        self.errors: list[str] = []
        self.last_eval: dict[str, float] = {}
        self.action_versions: dict[str, int] = {}  # agent -> newest policy version seen in its actions
        self._teacher_goals: dict[int, list[np.ndarray]] = defaultdict(list)
        self._lags: list[int] = []
        self._learner_thread = Offload(1, "learner")
        self._io = Offload(1, "trainer-io")  # one thread: the files are written in the order asked
        self._background: set[asyncio.Future] = set()  # episode completions that outlive their trial
        self._started = time.perf_counter() - state.wall_s
        self._episode_started = time.perf_counter()
        self.episode = state.episode        # episodes trained, checkpointed (if due) and published
        self._checkpointed = state.episode if restored else -1
        self._goal_records = state.goal_records
        # episodes trained -> the budget spent by then: an evaluation row of round e reports it
        self._budgets: dict[int, dict[str, int]] = {self.episode: budget_axes(self.learner.counters)}
        self.trial_report = TrialReport()
        self.gate = EpisodeGate(config, self.trial_report.evaluated)
        self._published_versions: dict[str, int] = {}  # agent -> learner version last announced
        self.last_checkpoint: dict[str, float | int | bool] = {}
        self.warmed_up: asyncio.Future | None = None  # start()'s warm-up (_warm_up), once started
        if point is not None:
            self._restore(state, point.goals, point.rows)

    def _restore(self, state: TrainerState, goals: list[GoalRecord], rows: dict[str, list[dict]]) -> None:
        """Take the killed run's bookkeeping back (the learner is already restored)."""
        self.stats.update(state.stats)
        self.errors = list(state.errors)
        self.last_eval = dict(state.last_eval)
        self.action_versions = dict(state.action_versions)
        for record in goals:
            if record.valid and record.teacher >= 0:
                self._teacher_goals[record.teacher].append(record.goal)
        self.metrics.restore(rows)
        log.info("resuming after episode %d (%d goals kept)", state.episode, len(goals))

    # ------------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        """Publish the weights the first trials wait for: the initial ones, or the checkpoint's.

        A fresh run checkpoints episode 0 first; the (empty) trial report goes out before
        the weights, so it exists when the launcher starts following it.
        """
        if self._checkpointed < 0:
            await self._learner_thread(self._save_checkpoint, self._trainer_state())
        await self._send_report()
        await self._publish(self.episode)
        self._episode_started = time.perf_counter()
        self._warm_up()

    def _warm_up(self) -> None:
        """While the first trials run, build what the trainer's start did not wait for: the
        optimisers (their first one imports ``torch._dynamo``), the plotting modules and the
        TensorBoard writer. Else the first update, figure and metrics row would pay for them."""
        self.warmed_up = asyncio.gather(self._learner_thread(self.learner.build_optimizers),
                                        self._io(import_plotting), self._io(lambda: self.metrics.writer))
        self._background.add(self.warmed_up)
        self.warmed_up.add_done_callback(self._background.discard)

    async def close(self) -> None:
        """Write the final weights, the stats and the plot; release everything."""
        try:
            if self._background:  # an episode still finishing (its trial's session is long gone)
                await asyncio.wait(set(self._background), timeout=CLOSE_WAIT_S)
            if self.gate.ready is None and self._checkpointed != self.episode:  # checkpoint.every > 1
                await self._learner_thread(self._save_checkpoint, self._trainer_state())
            await self._io(self._write_stats)
            if self.metrics.rows["metrics"] or self.metrics.rows["eval"]:
                await self._io(plot_run, self.run_dir)
                await self._draw_figures(self.episode, final=True)
            if self.tracker is not None:
                plot = self.run_dir / PLOT_FILE
                files = [*([plot] if plot.exists() else []), *(self.figures.latest if self.figures else [])]
                await self._io(self.tracker.log_files, files)
        finally:
            self.goals.close()
            self.metrics.close()
            if self.tracker is not None:
                self.tracker.close()
            self._learner_thread.close()
            self._io.close()

    # ------------------------------------------------------------------ trials

    async def record(self, record: TrialRecord) -> None:
        """Take one finished trial into account."""
        self.stats["trials"] += 1
        self.stats[f"trials_{record.mode}"] += 1
        self.stats["samples"] += record.samples
        self.stats["env_steps"] += record.env_steps
        if record.error:
            await self._fail(f"trial {record.trial_id} ({record.mode}, episode {record.episode}) "
                             f"failed: {record.error}")
            return
        self._lags += self._policy_lags(record)
        for agent, version in self._acting_agents(record).items():
            self.action_versions[agent] = max(self.action_versions.get(agent, 0), version)
        if record.mode == "train":
            await self._record_goal(record)
        bucket = self.gate.add(record)
        if bucket is None:
            return
        # Shielded: this runs inside the last trial's datalog session, which the orchestrator
        # cancels a few seconds (10 s) after the trial ends. An episode's updates take longer
        # than that on a loaded machine (driving: 10-40 s), and cancelling them mid-way left the
        # episode unpublished and the run waiting for ever.
        await asyncio.shield(self._detached(self._complete(record, bucket)))

    async def _complete(self, record: TrialRecord, bucket: list[TrialRecord]) -> None:
        if record.mode in ("train", "offline"):  # offline: a --from-goals run's episode
            await self._finish_episode(record.episode, bucket)
        elif record.mode == "eval":
            await self._finish_evaluation(record.episode, record.agent, bucket)
            if record.agent == "student":
                await self._draw_figures(record.episode, final=False)
            await self._send_report()
            await self._commit_ready()

    def _detached(self, work: Awaitable[None]) -> asyncio.Task:
        """``work`` as a task the core keeps (so it finishes even if its caller is cancelled);
        an error it raises after its caller is gone fails the run instead of vanishing."""
        task = asyncio.ensure_future(work)
        self._background.add(task)

        def done(finished: asyncio.Task) -> None:
            self._background.discard(finished)
            if not finished.cancelled() and finished.exception() is not None:
                log.error("finishing an episode failed: %s", finished.exception())
                self._spawn_failure(f"finishing an episode failed: {finished.exception()}")

        task.add_done_callback(done)
        return task

    def _spawn_failure(self, reason: str) -> None:
        failure = asyncio.ensure_future(self._fail(reason))
        self._background.add(failure)
        failure.add_done_callback(self._background.discard)

    async def lost(self, trial: LostTrial, samples: int) -> None:
        """A trial the orchestrator hard-ended (a service went away): reported, for the launcher to retry."""
        self.stats["trials"] += 1
        self.stats["trials_lost"] += 1
        self.stats["samples"] += samples
        log.warning("trial %s (%s, episode %d) lost: %s", trial.trial_id, trial.mode, trial.episode,
                    trial.reason)
        self.trial_report.lost.append(trial)
        await self._send_report()

    async def _send_report(self) -> None:
        if self.report is not None:
            await self.report(self.trial_report)

    async def fail(self, reason: str) -> None:
        """A problem outside any one trial's record (e.g. samples that do not make a turn)."""
        self.stats["trials"] += 1
        await self._fail(reason)

    async def _fail(self, reason: str) -> None:
        log.error("%s", reason)
        self.stats["trials_failed"] += 1
        self.errors.append(reason)
        await self._publish(self.stats["episodes"], error=reason)

    async def announce_error(self, reason: str) -> None:
        """Tell the launcher the run cannot go on (a fatal error of the trainer itself)."""
        log.error("%s", reason)
        self.errors.append(reason)
        await self._publish(self.stats["episodes"], error=reason)

    def _acting_agents(self, record: TrialRecord) -> dict[str, int]:
        """Agent -> the policy version its actions in ``record`` carried."""
        agents = {}
        for role, version in record.policy_versions.items():
            if role == "teacher":
                agents[teacher_name(record.require_outcome().teacher_index)] = version
            else:
                agents[record.agent if record.mode == "eval" else role] = version
        return agents

    def _policy_lags(self, record: TrialRecord) -> list[int]:
        """How many versions behind the last published weights each acting policy of ``record`` was."""
        versions = self._published_versions
        return [versions[agent] - version for agent, version in self._acting_agents(record).items()
                if agent in versions]

    async def _record_goal(self, record: TrialRecord) -> None:
        outcome = record.require_outcome()
        if outcome.teacher_index < 0 or outcome.goal is None:
            return
        # Awaited first, then added: other trials' records run meanwhile (no lost update).
        appended = await self._io(self.goals.append, [GoalRecord(
            episode=record.episode, teacher=outcome.teacher_index, trial=record.trial_id,
            start_state=outcome.start_state, goal=outcome.goal, valid=outcome.goal_valid,
            reason=outcome.invalid_reason, student_success=outcome.success.get("student", False))])
        self._goal_records += appended
        if outcome.goal_valid:
            self._teacher_goals[outcome.teacher_index].append(outcome.goal)

    # ------------------------------------------------------------------ episodes

    async def _finish_episode(self, episode: int, records: list[TrialRecord]) -> None:
        losses = await self._learner_thread(self._learn, [r.require_rollout() for r in records])
        self.stats["episodes"] = episode + 1
        self._budgets[episode + 1] = budget_axes(self.learner.counters)
        row = self._episode_row(episode + 1, records, losses)
        await self._io(self.metrics.add, "metrics", row)
        summary: dict[str, float] = {key: row[key] for key in ("coverage", "goal_validity", "student_success")
                                     if key in row}
        self.gate.trained(TrainedEpisode(episode + 1, summary))
        await self._commit_ready()
        self._episode_started = time.perf_counter()
        log.info("episode %d: %d trials, coverage %.3f, student success on teacher goals %.2f",
                 episode + 1, len(records), row["coverage"], row["student_success"])

    async def _commit_ready(self) -> None:
        """Checkpoint (if due) and publish the trained episode, once the evaluation round it ran beside is in.

        Episode ``e``'s evaluation round (on the weights of ``e``) runs beside its training
        trials; waiting for it makes every checkpoint hold whole rounds, and makes the
        announcement of ``e + 1`` the launcher's sign that everything of ``e`` is in.
        """
        ready = self.gate.take_ready()
        if ready is None:
            return
        episode, summary = ready.episodes_trained, ready.summary
        self.episode = episode
        every, last = self.config.checkpoint.every, self.config.curriculum.episodes
        if episode % every == 0 or episode >= last:
            await self._learner_thread(self._save_checkpoint, self._trainer_state())
        await self._publish(episode, {**summary, **self.last_eval})

    def _learn(self, rollouts: list[Rollout]) -> dict[str, float]:
        for rollout in rollouts:
            self.learner.observe(rollout)
        return self.learner.update()

    def _episode_row(self, episodes_trained: int, records: list[TrialRecord],
                     losses: dict[str, float]) -> dict[str, float | int]:
        outcomes = [r.require_outcome() for r in records]
        valid = [o for o in outcomes if o.goal_valid]
        now = time.perf_counter()
        env_steps = sum(r.env_steps for r in records)
        grid = self.task.coverage_grid
        all_goals = [g for goals in self._teacher_goals.values() for g in goals]
        row: dict[str, float | int] = {
            "episode": episodes_trained,
            "trials": len(records),
            "samples": sum(r.samples for r in records),
            "env_steps": env_steps,
            "env_steps_total": self.stats["env_steps"],
            "goal_validity": len(valid) / len(outcomes),
            "student_success": _mean([o.success.get("student", False) for o in valid]),
            "teacher_reward": _mean([o.rewards.get("teacher", 0.0) for o in outcomes]),
            "student_reward": _mean([o.rewards.get("student", 0.0) for o in valid]),
            "coverage": grid.coverage(np.asarray(all_goals)) if all_goals else 0.0,
        }
        for k in range(self.config.curriculum.n_teachers):
            goals = self._teacher_goals.get(k, [])
            row[f"coverage_teacher_{k}"] = grid.coverage(np.asarray(goals)) if goals else 0.0
        if self.config.curriculum.train_intern:
            attempted = [o for o in valid if o.attempted.get("intern")]
            row["intern_success"] = _mean([o.success["intern"] for o in attempted])
        lags, self._lags = self._lags, []
        row["policy_lag_mean"] = _mean(lags)
        row["policy_lag_max"] = int(max(lags)) if lags else 0
        row["episode_wall_s"] = now - self._episode_started
        row["env_steps_per_s"] = env_steps / max(now - self._episode_started, 1e-9)
        row["wall_s"] = now - self._started
        row.update({f"loss/{key}": value for key, value in sorted(losses.items())})
        return row

    async def _draw_figures(self, episode: int, final: bool) -> None:
        """The goal pictures, every ``figures.every`` student evaluation rounds and at the end (on the
        I/O thread, so the trials' samples keep flowing)."""
        if self.figures is None or self._eval_goals is None or episode == self._drawn_episode:
            return
        if not final and self._eval_rounds % self.config.figures.every:
            return
        self._drawn_episode = episode
        teacher_goals = {k: list(goals[-self.config.figures.recent_goals:])
                         for k, goals in sorted(self._teacher_goals.items())}
        for k in range(self.config.curriculum.n_teachers):
            teacher_goals.setdefault(k, [])
        # coverage needs every goal of a teacher, not only its recent ones
        coverage_goals = {k: list(goals) for k, goals in self._teacher_goals.items()}
        goals, success = self._eval_goals
        draw = self.figures.draw
        try:
            await self._io(draw, episode, teacher_goals, goals, success, coverage_goals)
        except Exception:  # pictures are a view of the run (logged with its traceback): training goes on
            log.exception("the goal figures of episode %d failed; no more are drawn", episode)
            self.figures = None

    async def _finish_evaluation(self, episodes_trained: int, agent: str, records: list[TrialRecord]) -> None:
        outcomes = [r.require_outcome() for r in records]
        successes = [outcome.success.get("student", False) for outcome in outcomes]
        if agent == "student":
            self._eval_rounds += 1
            attempted = [(o.goal, s) for o, s in zip(outcomes, successes, strict=True) if o.goal is not None]
            self._eval_goals = (np.asarray([goal for goal, _ in attempted]),
                                np.asarray([s for _, s in attempted], dtype=bool))
        key = "success_rate" if agent == "student" else f"{agent}_success_rate"
        rate = float(np.mean(successes))
        self.last_eval[key] = rate
        budget = self._budgets.get(episodes_trained, {})
        for old in [e for e in self._budgets if e < episodes_trained]:
            del self._budgets[old]
        await self._io(self.metrics.add, "eval", {
            "episode": episodes_trained, **budget, key: rate, "eval_trials": len(records),
            f"{key.removesuffix('success_rate')}mean_steps": float(np.mean([r.env_steps for r in records])),
            "wall_s": time.perf_counter() - self._started,
        })
        self.gate.round_evaluated(episodes_trained, agent)  # once its row is written: a checkpoint may follow
        log.info("evaluation after %d episodes: %s %.2f on %d random goals", episodes_trained, key, rate,
                 len(records))

    # ------------------------------------------------------------------ publishing and saving

    async def _publish(self, episode: int, summary: dict[str, float] | None = None, error: str = "") -> None:
        weights, versions = await self._learner_thread(self._weights)
        await self.publish(weights, Announcement(episode, versions, summary or {}, error))
        self._published_versions = versions

    def _weights(self) -> tuple[dict[str, bytes], dict[str, int]]:
        """Every agent's weights and the learner versions they are (taken together, on the learner thread)."""
        return ({agent: self.learner.policy_bytes(agent) for agent in self.learner.agent_names},
                self.learner.versions())

    def _trainer_state(self) -> TrainerState:
        """The bookkeeping a checkpoint of episode ``self.episode`` holds (taken on the event loop)."""
        return TrainerState(
            episode=self.episode, wall_s=time.perf_counter() - self._started,
            goal_records=self._goal_records, goal_bytes=self.goals.size(),
            stats=dict(self.stats), errors=list(self.errors), last_eval=dict(self.last_eval),
            action_versions=dict(self.action_versions))

    def _save_checkpoint(self, state: TrainerState) -> None:
        """Everything a resumed run needs (:mod:`mtasp.run.checkpoint`), swapped in whole."""
        saved = save_checkpoint(self.run_dir, self.learner, state, self.config.checkpoint.buffer_tail)
        self._checkpointed = state.episode
        self.last_checkpoint = {"episode": state.episode, "bytes": saved.bytes,
                                "seconds": round(saved.seconds, 4), "exact_replay": saved.exact_replay}
        log.info("checkpoint of episode %d: %d bytes in %.3f s", state.episode, saved.bytes, saved.seconds)

    def _write_stats(self) -> None:
        stats = {**dict(sorted(self.stats.items())), "errors": self.errors,
                 "learner_versions": self.learner.versions(), "action_versions": self.action_versions,
                 "checkpoint": self.last_checkpoint, "lost": [vars(t) for t in self.trial_report.lost],
                 "pending": self.gate.pending()}
        atomic_write(self.run_dir / STATS_FILE, (json.dumps(stats, indent=2) + "\n").encode())



def _mean(values: list) -> float:
    """The mean of ``values`` as a float (0.0 for none)."""
    return float(np.mean(values)) if values else 0.0
