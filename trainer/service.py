"""The datalog implementation: one session per trial, samples -> TrialRecord -> TrainerCore."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable

import cogment
from cogment.datalog import DatalogSession

from mtasp.run.core import TrainerCore
from mtasp.spec import pb
from mtasp.trial import codec
from mtasp.trial.codec import CodecError
from mtasp.trial.record import RecordError, TrialRecorder
from mtasp.trial.reports import LostTrial, termination_reason

log = logging.getLogger("mtasp.trainer")


class TrainerService:
    """Feeds every trial's samples to the core; knows how many trials are still streaming.

    Any exception while handling a trial (a full disk, a removed run folder, a bug) goes to
    ``on_fatal``: the SDK would only log it, and the run would wait for weights that never come.
    """

    def __init__(self, core: TrainerCore, on_fatal: Callable[[BaseException], Awaitable[None]]) -> None:
        self.core = core
        self.on_fatal = on_fatal
        self.active = 0
        self._idle = asyncio.Event()
        self._idle.set()

    def register(self, context: cogment.Context) -> None:
        context.register_datalog(impl=self.datalog)

    async def datalog(self, session: DatalogSession) -> None:
        session.start()
        self.active += 1
        self._idle.clear()
        try:
            await self._consume(session)
        except Exception as error:  # every cause must end the run, loudly
            log.exception("trial %s: the trainer cannot go on", session.trial_id)
            await self.on_fatal(error)
        finally:
            self.active -= 1
            if self.active == 0:
                self._idle.set()

    async def _consume(self, session: DatalogSession) -> None:
        params = session.trial_parameters
        env_config: pb.EnvConfig = params.environment_config or pb.EnvConfig()
        config = env_config.trial
        roles = [actor.actor_class for actor in params.actors]
        recorder = TrialRecorder(session.trial_id, self.core.task.spec, config, self.core.trained_roles)
        termination = None  # the orchestrator's reason, if it hard-ended the trial
        try:
            async for sample in session.all_samples():
                termination = termination_reason(sample.events) or termination
                received = sample.get_observation(0)
                actions = {}
                for index, role in enumerate(roles):
                    action = sample.get_action(index)
                    if action is not None and action.status == cogment.ActorStatus.ACTIVE:
                        actions[role] = action.action
                recorder.add(received.observation if received is not None else None, actions)
            record = recorder.finish()
        except (RecordError, CodecError) as error:
            if termination is None:
                await self.core.fail(f"trial {session.trial_id}: {error}")
            else:  # samples cut short by the hard end
                await self._lost(session.trial_id, config, termination, recorder.samples)
            return
        if termination is not None and record.outcome is None:
            await self._lost(session.trial_id, config, termination, recorder.samples)
            return
        await self.core.record(record)

    async def _lost(self, trial_id: str, config: pb.TrialConfig, termination: str, samples: int) -> None:
        mode = codec.PB_TO_MODE.get(config.mode, "train")
        lost = LostTrial(trial_id, mode, config.episode, config.trial_index, termination)
        await self.core.lost(lost, samples)

    async def drain(self, timeout_s: float) -> None:
        """Wait (bounded) for the trials still streaming samples to finish."""
        try:
            await asyncio.wait_for(self._idle.wait(), timeout_s)
        except TimeoutError:
            log.warning("stopping with %d trials still streaming samples", self.active)
