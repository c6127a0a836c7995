"""The environment implementation: drives a :class:`~mtasp.trial.turn.TurnMachine` per trial.

Every tick it sends one observation to all actors, takes the action of the actor whose
phase it is, and steps the task on a worker thread (so the event loop keeps serving the
other trials). At the end it sends R_T, R_S and the intern's reward as Cogment rewards
and the :class:`~mtasp.trial.turn.TurnOutcome` on the final observation. Anything that goes
wrong in a trial (a bad config, a bad action, a simulator error) ends that trial with an
outcome whose ``error`` says what, which the trainer and the launcher report. An optional
learner (a client intern, ``docs/interns.md``) whose action the orchestrator marks unavailable
leaves the turn (:meth:`~mtasp.trial.turn.TurnMachine.leave`) and the trial goes on without it.
"""

from __future__ import annotations

import logging

import cogment
from cogment.environment import EnvironmentSession

from mtasp.sdk.context import Offload
from mtasp.spec import pb
from mtasp.tasks.pool import TaskPool
from mtasp.trial import codec
from mtasp.trial.turn import LEARNERS, Role, Tick, TurnMachine

log = logging.getLogger("mtasp.environment")


# Learners that may be missing from a trial (a client intern that never joined, or left):
# the orchestrator marks their actions unavailable, and they leave the turn (TurnMachine.leave).
OPTIONAL_LEARNERS: tuple[Role, ...] = ("intern",)


def _leave(machine: TurnMachine, roles: list[Role]) -> Tick | None:
    """Let ``roles`` leave the turn; the next tick if the acting one was among them."""
    ticks = [machine.leave(role) for role in roles]
    return next((tick for tick in ticks if tick is not None), None)


class TrialError(Exception):
    """Ends a trial with an error outcome; the message says why."""


class EnvironmentService:
    """The ``turn`` environment implementation and the resources its trials share."""

    def __init__(self, workers: int) -> None:
        self.offload = Offload(workers, "env-step")
        self.tasks = TaskPool()
        self.trials_run = 0

    def register(self, context: cogment.Context) -> None:
        context.register_environment(impl=self.impl, impl_name="turn")

    def close(self) -> None:
        self.tasks.close()
        self.offload.close()

    async def impl(self, session: EnvironmentSession) -> None:
        config: pb.EnvConfig = session.config
        names = {actor.actor_class_name: actor.actor_name for actor in session.get_active_actors()}
        indices = {actor.actor_class_name: index for index, actor in enumerate(session.get_active_actors())}
        self.trials_run += 1
        task, healthy, started = None, True, False
        try:
            learners = tuple(role for role in LEARNERS if role in names)
            task = await self.offload(self.tasks.acquire, config.task, config.task_options_json)
            machine = TurnMachine(task, codec.decode_env_config(config, learners, task.spec))
            if machine.config.mode == "train" and "teacher" not in names:
                raise TrialError("a training trial needs a teacher actor")
            tick = await self.offload(machine.start)
            session.start([("*", codec.encode_observation(tick, task.spec))])
            started = True
            await self._run(session, machine, tick, indices, names)
        except Exception as error:  # any failure ends this trial, not the service (logged below)
            healthy = False
            reason = str(error) if isinstance(error, TrialError) else f"{type(error).__name__}: {error}"
            log.error("trial %s failed: %s", session.get_trial_id(), reason,
                      exc_info=not isinstance(error, TrialError | codec.CodecError))
            await self._end_failed(session, config, reason, started)
        finally:
            if task is not None:
                self.tasks.release(task, config.task, config.task_options_json, healthy)

    async def _run(self, session: EnvironmentSession, machine: TurnMachine, tick: Tick,
                   indices: dict[str, int], names: dict[str, str]) -> None:
        spec = machine.task.spec
        async for event in session.all_events():
            acting = tick.role
            if acting is None:
                continue  # ended: the SDK wants the implementation to run until the final event
            if event.type == cogment.EventType.ENDING:
                raise TrialError("the trial was terminated before the turn finished")
            if event.type != cogment.EventType.ACTIVE or not event.actions:
                continue
            absent = [role for role in OPTIONAL_LEARNERS if role in machine.config.learners
                      and event.actions[indices[role]].status != cogment.ActorStatus.ACTIVE]
            left = await self.offload(_leave, machine, absent) if absent else None
            if left is not None:
                tick = left  # the acting (optional) learner left: its phase ended, its action is void
            else:
                received = event.actions[indices[acting]]
                if received.status != cogment.ActorStatus.ACTIVE or received.action is None:
                    raise TrialError(f"the {acting} actor did not act at step {tick.step} "
                                       f"({received.status.name})")
                values = codec.decode_action(received.action, spec)
                tick = await self.offload(machine.step, values)
            if not tick.done:
                session.produce_observations([("*", codec.encode_observation(tick, spec))])
                continue
            outcome = machine.outcome
            for role, reward in outcome.rewards.items():
                session.add_reward(value=reward, confidence=1.0, to=[names[role]])
            session.end([("*", codec.encode_observation(tick, spec, outcome))])

    @staticmethod
    async def _end_failed(session: EnvironmentSession, config: pb.EnvConfig, reason: str,
                    started: bool) -> None:
        """End the trial with a final observation whose outcome carries ``reason``."""
        final = pb.Observation(phase=pb.PHASE_DONE, outcome=pb.TrialOutcome(
            complete=False, error=reason, mode=config.mode, episode=config.trial.episode,
            teacher_index=config.teacher_index))
        if session.is_trial_over():
            return
        if not started:
            session.start()
        session.end([("*", final)])
        async for _ in session.all_events():
            pass  # until the final event, as the SDK requires
