"""The launcher: Algorithm 1's episodes as Cogment trials, in step with the trainer.

For each episode ``e``: start its ``N * m`` training trials (after the evaluation round
that is due, if any), keeping ``P`` trials in flight; wait for them all to end; then wait
for the trainer's :class:`~mtasp.sdk.model_sync.Announcement` of episode ``e + 1`` (the student
version it publishes after updating every agent). Trials of episode ``e + 1`` ask their
actors for at least the weights that announcement names. A final evaluation round runs
after the last episode.

Failure is loud and bounded: a trial that does not end within ``trial_timeout_s``, a
publication that does not come within ``publish_timeout_s``, a trial the orchestrator
refuses, or an error the trainer announces (a failed trial) stops the run with a
:class:`~mtasp.errors.UserError` naming it. Ctrl-C terminates the trials in flight.

Lost trials are retried: a trial that the orchestrator hard-ended because a service went
away (the trainer reports it, :mod:`mtasp.trial.reports`) is logged, counted in the stats,
noted on the progress bar, and started again as ``TRIAL-rK`` after a backoff
(``launcher.trial_retries`` times at most, waiting ``launcher.retry_backoff_s`` doubled each
time). A resumed run (``mtasp train --resume``) starts at the episode the trainer announces.

Interns (docs/interns.md): while a live intern's lease in ``RUN_DIR/intern/`` is fresh, a
training trial gets its optional ``cogment://client`` slot (waiting at most
``launcher.intern_join_timeout_s`` for it to join), and with ``launcher.wait_for_intern_s`` the
first trials wait for an intern's lease; an offline run (``offline.goals``) plays
offline trials of the recorded goals instead of teachers' trials.
"""

from __future__ import annotations

import asyncio
import contextlib
import inspect
import json
import logging
import time
from collections import Counter, defaultdict
from collections.abc import Awaitable
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import ModuleType
from typing import Any, TypeVar

import cogment
import grpc
from tqdm import tqdm

from mtasp.atomic import atomic_write
from mtasp.config.run import RunConfig
from mtasp.errors import UserError
from mtasp.intern.lease import intern_attached
from mtasp.intern.offline import load_recorded_goals, recorded_goal_trials
from mtasp.sdk.model_sync import ANNOUNCING_AGENT, Announcement, model_id
from mtasp.stack.processes import LAUNCHER_STATS_FILE
from mtasp.tasks.catalog import task_spec
from mtasp.trial.plan import TrialPlan, evaluation_due, evaluation_trials, training_trials
from mtasp.trial.reports import LostTrial, ReportFollower, evaluation_key

from .trials import Endpoints, trial_parameters

log = logging.getLogger("mtasp.launcher")
STATS_FILE = LAUNCHER_STATS_FILE
MAX_BACKOFF_S = 30.0
LEASE_POLL_S = 0.05  # how often the launcher looks for an expected intern's lease file
TERMINATE_TIMEOUT_S = 10.0
T = TypeVar("T")


@dataclass
class LaunchStats:
    """What the launcher did; written next to the trainer's stats for comparison."""

    trials_started: int = 0
    trials_ended: int = 0
    samples: int = 0                       # sum over ended trials of their ticks (= datalog samples)
    by_mode: Counter = field(default_factory=Counter)
    # mode[+intern] -> summed start-to-end seconds
    trial_s: defaultdict[str, float] = field(default_factory=lambda: defaultdict(float))
    intern_slots: int = 0                  # ended trials that carried a live intern's slot
    first_intern_episode: int = -1         # the episode of the first trial that carried it
    episodes: int = 0
    wall_s: float = 0.0
    interrupted: bool = False
    error: str = ""
    trials_lost: int = 0                   # trials the trainer reported lost (a service went away)
    trials_stalled: int = 0                # trials hard-ended here for making no progress (InactivityWatch)
    retries: int = 0                       # ... and started again
    lost: list[dict[str, Any]] = field(default_factory=list)  # each one: id, mode, episode, reason
    sessions: int = 0                      # launcher runs of this run folder (1 + the resumes)
    first_trial_at: float = 0.0            # Unix time this session's first trial started (0: none yet)

    def to_dict(self) -> dict[str, Any]:
        return {"trials_started": self.trials_started, "trials_ended": self.trials_ended,
                "samples": self.samples, "by_mode": dict(self.by_mode), "episodes": self.episodes,
                "trial_s": dict(self.trial_s), "intern_slots": self.intern_slots,
                "first_intern_episode": self.first_intern_episode,
                "wall_s": self.wall_s, "interrupted": self.interrupted, "error": self.error,
                "trials_lost": self.trials_lost, "trials_stalled": self.trials_stalled,
                "retries": self.retries, "lost": self.lost, "sessions": self.sessions,
                "first_trial_at": self.first_trial_at}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LaunchStats:
        """The stats of the sessions before a resume: their counts go on; ``interrupted``/``error``
        are each session's own."""
        stats = cls(**{key: data[key] for key in (
            "trials_started", "trials_ended", "samples", "episodes", "intern_slots", "first_intern_episode",
            "wall_s", "trials_lost", "trials_stalled", "retries") if key in data})
        stats.by_mode = Counter(data.get("by_mode", {}))
        stats.trial_s = defaultdict(float, data.get("trial_s", {}))
        stats.lost = list(data.get("lost", []))
        stats.sessions = int(data.get("sessions", 1))
        return stats


class AnnouncementFollower:
    """Follows the student model's versions: the trainer's announcements, in order."""

    def __init__(self, registry: Any, run_id: str) -> None:
        self.registry = registry
        self.model = model_id(run_id, ANNOUNCING_AGENT)
        self.latest: Announcement | None = None
        self.error = asyncio.get_running_loop().create_future()
        self._changed = asyncio.Condition()
        self._task: asyncio.Task | None = None

    async def start(self, timeout_s: float) -> Announcement:
        """Begin following; return the first announcement (the initial weights).

        The trainer publishes its initial weights before it serves, so once its endpoint
        answers the model exists; if not, this run and that trainer do not belong together.
        """
        if await self.registry.get_model_info(self.model) is None:
            raise UserError(f"the model registry has no {self.model}: is the trainer at the datalog "
                            f"endpoint running with this run id?")
        self._task = asyncio.create_task(self._follow())
        return await self.wait_for(0, timeout_s)

    async def _follow(self) -> None:
        try:
            async for info in self.registry.iteration_updates(self.model):
                announcement = Announcement.from_properties(info.properties)
                async with self._changed:
                    self.latest = announcement
                    self._changed.notify_all()
                if announcement.error:
                    self._set_error(f"the trainer reported: {announcement.error}")
        except (grpc.aio.AioRpcError, cogment.CogmentError) as error:
            self._set_error(f"lost the model registry while following {self.model}: {error}")
        else:
            self._set_error(f"the model registry stopped announcing {self.model}")

    def _set_error(self, message: str) -> None:
        if not self.error.done():
            self.error.set_result(message)

    async def wait_for(self, episode: int, timeout_s: float) -> Announcement:
        """The first announcement of at least ``episode`` episodes (bounded; errors raise)."""
        async def arrived() -> Announcement:
            async with self._changed:
                while (latest := self.latest) is None or latest.episode < episode:
                    await self._changed.wait()
                return latest

        try:
            return await race(arrived(), self.error, timeout_s)
        except TimeoutError:
            raise UserError(f"the trainer did not publish the weights of episode {episode} within "
                            f"{timeout_s:.0f} s (see the trainer's log)") from None

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)


async def race(work: Awaitable[T], error: asyncio.Future, timeout_s: float | None = None) -> T:
    """``work``'s result, unless ``error`` resolves first (-> UserError) or time runs out.

    ``work`` never outlives the race: cancelled with it (Ctrl-C, a dead service), it is
    cancelled too, so no orphan task ends later with an exception that no one reads.
    """
    task = asyncio.ensure_future(work)
    try:
        done, _ = await asyncio.wait({task, error}, timeout=timeout_s, return_when=asyncio.FIRST_COMPLETED)
        if task in done:
            return task.result()
        if error in done:
            raise UserError(error.result())
        raise TimeoutError
    finally:
        await cancel_and_wait(task)


async def cancel_and_wait(task: asyncio.Future) -> None:
    """Cancel ``task`` if it still runs and wait for it to finish (its outcome is dropped)."""
    if not task.done():
        task.cancel()
    await asyncio.gather(task, return_exceptions=True)


class TrialWatcher:
    """One ``WatchTrials`` stream; resolves a future per trial when it ends.

    When the stream dies (it ends, or the SDK re-raises a gRPC error), every pending
    future fails, and so does every later :meth:`expect`: no trial waits for an end that
    cannot come. :meth:`close` cancels the pending futures instead (the SDK's stream ends
    cleanly when cancelled: that is not a lost orchestrator).
    """

    LOST = "lost the orchestrator while trials were running"

    def __init__(self, controller: Any) -> None:
        self.controller = controller
        self._ended: dict[str, asyncio.Future] = {}
        self._task: asyncio.Task | None = None
        self._dead: str | None = None   # why the stream stopped, once it has
        self._closing = False

    def start(self) -> None:
        self._task = asyncio.create_task(self._watch())

    def expect(self, trial_id: str) -> asyncio.Future:
        future = asyncio.get_running_loop().create_future()
        if self._dead is not None:
            future.set_exception(UserError(self._dead))
        else:
            self._ended[trial_id] = future
        return future

    def forget(self, trial_id: str, future: asyncio.Future) -> None:
        """Stop expecting ``trial_id`` (its start failed): ``future`` is cancelled, or its failure read."""
        self._ended.pop(trial_id, None)
        if not future.done():
            future.cancel()
        elif not future.cancelled():
            future.exception()  # read, so that no "exception was never retrieved" is logged

    async def _watch(self) -> None:
        reason = self.LOST
        try:
            async for info in self.controller.watch_trials(trial_state_filters=[cogment.TrialState.ENDED],
                                                           full_info=True):
                future = self._ended.pop(info.trial_id, None)
                if future is not None and not future.done():
                    future.set_result(info)
        except (grpc.aio.AioRpcError, cogment.CogmentError) as error:
            reason = f"{self.LOST} (the trial watch failed: {error})"
        finally:
            self._stop(None if self._closing else reason)

    def _stop(self, reason: str | None) -> None:
        """Resolve every pending future: failed with ``reason``, or cancelled when closing."""
        self._dead = reason or "the trial watcher is closed"
        pending, self._ended = self._ended, {}
        for future in pending.values():
            if future.done():
                continue
            if reason is None:
                future.cancel()
            else:
                future.set_exception(UserError(reason))

    async def close(self) -> None:
        self._closing = True
        if self._task is not None:
            await cancel_and_wait(self._task)
        self._stop(None)


class InactivityWatch:
    """Hard-ends the launcher's trials that make no progress for ``max_inactivity_s``.

    The official orchestrator ends such trials only when a trial starts (at its garbage
    collection), so a trial whose environment died would wait for the next start, or, at the
    end of a round, forever. Polled here, they end on time; the trainer then reports them lost
    and the launcher retries them, as for any trial a service took down.
    """

    def __init__(self, controller: Any, in_flight: set[str], max_inactivity_s: float) -> None:
        self.controller = controller
        self.in_flight = in_flight
        self.max_inactivity_s = max_inactivity_s
        self._progress: dict[str, tuple[int, float]] = {}  # trial id -> (tick, when it was seen)
        self._task: asyncio.Task | None = None
        self.terminated = 0

    def start(self) -> None:
        self._task = asyncio.create_task(self._watch())

    async def _watch(self) -> None:
        period = max(1.0, self.max_inactivity_s / 4)
        while True:
            await asyncio.sleep(period)  # a polling period, not a synchronisation
            with contextlib.suppress(grpc.aio.AioRpcError):
                await self.check()

    async def check(self) -> None:
        ids = sorted(self.in_flight)
        infos = await self.controller.get_trial_info(ids) if ids else []
        now, stuck = time.monotonic(), []
        for info in infos:
            tick, since = self._progress.get(info.trial_id, (-1, now))
            if info.tick_id != tick:
                self._progress[info.trial_id] = (info.tick_id, now)
            elif now - since > self.max_inactivity_s and info.state != cogment.TrialState.ENDED:
                stuck.append(info.trial_id)
        for trial_id in set(self._progress) - set(ids):
            del self._progress[trial_id]
        if stuck:
            log.warning("trials %s made no progress for %.0f s (launcher.max_inactivity_s): hard-ending"
                        " them; they will be retried", ", ".join(stuck), self.max_inactivity_s)
            self.terminated += len(stuck)
            await self.controller.terminate_trial(stuck, hard=True)

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)


class Launcher:
    """Runs one training run's trials against running services."""

    def __init__(self, config: RunConfig, run_id: str, endpoints: Endpoints, progress: bool = True,
                 run_dir: Path | None = None, services_starting_s: float = 0.0) -> None:
        """``services_starting_s``: the services were started with this launcher (``mtasp train``
        starts it while they start): how long they may take to answer, instead of
        ``launcher.connect_timeout_s``."""
        self.config = config
        self.connect_timeout_s = max(config.launcher.connect_timeout_s, services_starting_s)
        self.run_id = run_id
        self.endpoints = endpoints
        self.spec = task_spec(config.task)
        self.stats = LaunchStats()
        self.progress = progress
        self.run_dir = run_dir  # where a live intern's lease is looked for (None: no live intern)
        # An offline run (mtasp train --from-goals) trains on recorded goals instead of teachers'.
        self._recorded = load_recorded_goals(config) if config.offline.goals else None
        self._in_flight: set[str] = set()
        self._clock = (time.perf_counter(), 0.0)  # (this session's start, the wall time of the ones before)

    def save_stats(self) -> None:
        """``RUN/launcher_stats.json`` now (after every episode and at the end), so a resume carries it on."""
        if self.run_dir is not None:
            text = json.dumps(self.stats.to_dict(), indent=2) + "\n"
            atomic_write(self.run_dir / STATS_FILE, text.encode())

    def _count_wall_time(self) -> None:
        """``stats.wall_s``: the sessions before this one, plus this one so far."""
        started, before = self._clock
        self.stats.wall_s = before + time.perf_counter() - started

    async def run(self) -> LaunchStats:
        self._clock = (time.perf_counter(), self.stats.wall_s)
        self.stats.sessions += 1
        self.stats.first_trial_at = 0.0
        self.stats.interrupted, self.stats.error = False, ""
        await check_endpoints(self.endpoints, self.connect_timeout_s)
        context = cogment.Context(user_id="mtasp-launcher", cog_settings=_cog_settings())
        controller = context.get_controller(cogment.Endpoint(self.endpoints.orchestrator))
        if inspect.isawaitable(controller):  # cogment://discover: the SDK asks the directory first
            controller = await controller
        registry = await context.get_model_registry_v2(cogment.Endpoint(self.endpoints.model_registry))
        self.controller = controller
        watcher = TrialWatcher(controller)
        inactivity = InactivityWatch(controller, self._in_flight, self.config.launcher.max_inactivity_s)
        follower = AnnouncementFollower(registry, self.run_id)
        self._reports = ReportFollower(registry, self.run_id)
        self._bar = bar = tqdm(total=self.config.curriculum.episodes, unit="episode",
                               disable=not self.progress, dynamic_ncols=True,
                               desc=f"{self.config.task} N={self.config.curriculum.n_teachers}")
        try:
            watcher.start()
            inactivity.start()
            self._reports.start()
            announcement = await follower.start(self.config.launcher.publish_timeout_s)
            await self._wait_for_intern()
            await self._episodes(watcher, follower, announcement, bar)
        except asyncio.CancelledError:
            self.stats.interrupted = True
            raise
        except UserError as error:
            self.stats.error = str(error)
            raise
        finally:
            bar.close()
            await self._terminate_in_flight()
            await watcher.close()
            await inactivity.close()
            self.stats.trials_stalled = inactivity.terminated
            await follower.close()
            await self._reports.close()
            self._count_wall_time()
        return self.stats

    async def _episodes(self, watcher: TrialWatcher, follower: AnnouncementFollower,
                        announcement: Announcement, bar: tqdm) -> None:
        config, c = self.config, self.config.curriculum
        bar.update(min(announcement.episode, c.episodes))  # a resumed run starts where the trainer is
        self.stats.episodes = announcement.episode
        for episode in range(announcement.episode, c.episodes):
            plans = evaluation_trials(config, self.run_id, episode) if evaluation_due(config, episode) else []
            plans += self._training_plans(episode)
            published = follower.wait_for(episode + 1, config.launcher.publish_timeout_s)
            announcement = await self._run_round(plans, watcher, announcement, follower, published)
            self.stats.episodes = episode + 1
            self._count_wall_time()
            self.save_stats()
            bar.set_postfix(_postfix(announcement.summary), refresh=False)
            bar.update(1)
        final = evaluation_trials(config, self.run_id, c.episodes)
        keys = {evaluation_key(plan.episode, plan.agent) for plan in final}
        evaluated = race(self._reports.wait(lambda report: keys <= set(report.evaluated)), follower.error,
                         config.launcher.publish_timeout_s)
        await self._run_round(final, watcher, announcement, follower, evaluated)

    async def _run_round(self, plans: list[TrialPlan], watcher: TrialWatcher, announcement: Announcement,
                         follower: AnnouncementFollower, done: Awaitable[T]) -> T:
        """Run ``plans``, and again those the trainer reports lost, until ``done`` (the round is in).

        ``done`` is what says the trainer has every trial of the round: the next episode's
        announcement, or the final evaluation in the trial report.
        """
        done_task = asyncio.ensure_future(done)
        attempts = {plan.trial_id: (plan, 0) for plan in plans}  # trial id -> (its first plan, retry)
        batch = plans
        try:
            while True:
                if batch:
                    await race(self._run_trials(batch, watcher, announcement), follower.error)
                lost = await self._lost_before(done_task, attempts)
                if lost is None:
                    return done_task.result()
                batch = await self._retry(lost, attempts)
        except TimeoutError:
            limit = self.config.launcher.publish_timeout_s
            raise UserError(f"the trainer did not report the trials of episode {plans[0].episode} within "
                            f"{limit:.0f} s (see the trainer's log)") from None
        finally:
            await cancel_and_wait(done_task)

    async def _lost_before(self, done: asyncio.Future,
                           attempts: dict[str, tuple[TrialPlan, int]]) -> list[LostTrial] | None:
        """The trials of ``attempts`` the trainer reports lost, or None once ``done`` is first."""
        lost = asyncio.ensure_future(self._reports.lost_among(set(attempts)))
        try:
            await asyncio.wait({done, lost}, return_when=asyncio.FIRST_COMPLETED)
            return None if done.done() else lost.result()
        finally:
            await cancel_and_wait(lost)

    async def _retry(self, lost: list[LostTrial],
                     attempts: dict[str, tuple[TrialPlan, int]]) -> list[TrialPlan]:
        """Report lost trials (log, stats, progress bar) and, after a backoff, their next attempts."""
        limits = self.config.launcher
        plans = []
        for trial in lost:
            plan, attempt = attempts.pop(trial.trial_id)
            self.stats.trials_lost += 1
            self.stats.lost.append({"trial_id": trial.trial_id, "mode": trial.mode, "episode": trial.episode,
                                    "reason": trial.reason})
            if attempt >= limits.trial_retries:
                raise UserError(f"trial {trial.trial_id} was lost ({trial.reason}); it was tried "
                                f"{attempt + 1} times (launcher.trial_retries = {limits.trial_retries})")
            retry = replace(plan, trial_id=f"{plan.trial_id}-r{attempt + 1}")
            attempts[retry.trial_id] = (plan, attempt + 1)
            plans.append(retry)
            self.stats.retries += 1
            self._note(f"trial {trial.trial_id} lost: {trial.reason}; retrying as {retry.trial_id}")
        self._bar.set_postfix({"lost": self.stats.trials_lost}, refresh=True)
        worst = max(attempts[plan.trial_id][1] for plan in plans)
        await asyncio.sleep(min(limits.retry_backoff_s * 2 ** (worst - 1), MAX_BACKOFF_S))
        return plans

    def _note(self, message: str) -> None:
        """A warning in the log, above the progress bar when there is one."""
        if self.progress:
            self._bar.write(f"launcher: warning: {message}")
        log.warning("%s", message)

    def _training_plans(self, episode: int) -> list[TrialPlan]:
        if self._recorded is not None:
            return recorded_goal_trials(self.config, self.run_id, episode, self._recorded)
        return training_trials(self.config, self.run_id, episode)

    async def _wait_for_intern(self) -> None:
        """Wait (``launcher.wait_for_intern_s`` at most) for a live intern's fresh lease, polling the file."""
        wait_s = self.config.launcher.wait_for_intern_s
        if (wait_s <= 0 or self.run_dir is None or self._recorded is not None
                or self.config.curriculum.train_intern):  # no run folder, or no trial would carry the slot
            return
        deadline = time.monotonic() + wait_s
        while not await asyncio.to_thread(intern_attached, self.run_dir, self.run_id):
            if time.monotonic() >= deadline:
                log.warning("no live intern attached within launcher.wait_for_intern_s (%g s): "
                            "the run goes on without one", wait_s)
                return
            await asyncio.sleep(LEASE_POLL_S)
        log.info("a live intern is attached: the trials start")

    async def _intern_slot(self, plan: TrialPlan) -> bool:
        """Whether ``plan`` gets the optional live-intern slot (a training trial, a fresh lease).

        The lease file is read on a worker thread: a slow disk does not stall the loop.
        """
        if plan.mode != "train" or self.run_dir is None or self.config.curriculum.train_intern:
            return False
        return await asyncio.to_thread(intern_attached, self.run_dir, self.run_id)

    async def _run_trials(self, plans: list[TrialPlan], watcher: TrialWatcher,
                          announcement: Announcement) -> None:
        """Run ``plans`` with at most P in flight, in order; the first failure cancels the rest."""
        slots = asyncio.Semaphore(self.config.launcher.trials_in_flight)

        async def one(plan: TrialPlan) -> None:
            async with slots:
                await self._run_trial(plan, watcher, announcement)

        try:
            async with asyncio.TaskGroup() as group:
                for plan in plans:
                    group.create_task(one(plan))
        except BaseExceptionGroup as group:
            raise _first_user_error(group) from None

    async def _run_trial(self, plan: TrialPlan, watcher: TrialWatcher, announcement: Announcement) -> None:
        intern = await self._intern_slot(plan)
        if intern and self.stats.first_intern_episode < 0:
            self.stats.first_intern_episode = plan.episode
        params = trial_parameters(plan, self.config, self.spec, self.run_id, self.endpoints, announcement,
                                  intern_client=intern)
        ended = watcher.expect(plan.trial_id)
        began = time.perf_counter()
        try:
            trial_id = await self.controller.start_trial(trial_id_requested=plan.trial_id,
                                                         trial_params=params)
        except grpc.aio.AioRpcError as error:
            watcher.forget(plan.trial_id, ended)
            raise UserError(f"the orchestrator refused trial {plan.trial_id}: {error.details()}") from None
        except BaseException:
            watcher.forget(plan.trial_id, ended)
            raise
        if trial_id != plan.trial_id:
            watcher.forget(plan.trial_id, ended)
            raise UserError(f"the orchestrator did not start trial {plan.trial_id} (is the id already used?)")
        self._in_flight.add(trial_id)
        self.stats.first_trial_at = self.stats.first_trial_at or time.time()
        self.stats.trials_started += 1
        self.stats.by_mode[plan.mode] += 1
        try:
            info = await asyncio.wait_for(ended, self.config.launcher.trial_timeout_s)
        except TimeoutError:
            limit = self.config.launcher.trial_timeout_s
            raise UserError(f"trial {trial_id} did not end within {limit:.0f} s "
                            "(see the environment and actor logs)") from None
        self._in_flight.discard(trial_id)
        self.stats.trials_ended += 1
        self.stats.trial_s[plan.mode + ("+intern" if intern else "")] += time.perf_counter() - began
        self.stats.intern_slots += int(intern)
        self.stats.samples += int(info.tick_id) + 1

    async def _terminate_in_flight(self) -> None:
        """Hard-terminate the trials still running (after an error or Ctrl-C), bounded."""
        if not self._in_flight:
            return
        ids, self._in_flight = sorted(self._in_flight), set()
        log.warning("terminating %d trials in flight", len(ids))
        try:
            await asyncio.wait_for(self.controller.terminate_trial(ids, hard=True), TERMINATE_TIMEOUT_S)
        except (grpc.aio.AioRpcError, cogment.CogmentError, TimeoutError) as error:
            # The run is stopping anyway; the orchestrator ends them at max_inactivity_s.
            log.warning("could not terminate trials %s: %s", ", ".join(ids), error)


def _first_user_error(group: BaseExceptionGroup) -> BaseException:
    """The first :class:`UserError` in ``group`` (the cause the user should read), else the group."""
    matched: BaseException | None = group.split(UserError)[0]
    while matched is not None and isinstance(matched, BaseExceptionGroup):
        matched = matched.exceptions[0]
    return matched if matched is not None else group


def _postfix(summary: dict[str, float]) -> dict[str, str]:
    names = {"success_rate": "success", "coverage": "coverage", "student_success": "reached"}
    return {short: f"{summary[key]:.2f}" for key, short in names.items() if key in summary}


def _cog_settings() -> ModuleType:
    from mtasp.spec import cog_settings

    return cog_settings


async def check_endpoints(endpoints: Endpoints, timeout_s: float = 10.0) -> None:
    """Fail fast, naming the service, when one of the run's services does not answer."""
    from mtasp.sdk.context import check_reachable

    names = {"orchestrator": endpoints.orchestrator, "model registry": endpoints.model_registry,
             "environment service": endpoints.environment, "actor service": endpoints.actors,
             "trainer (datalog)": endpoints.datalog}
    await asyncio.gather(*(check_reachable(url, name, timeout_s) for name, url in names.items()))
