"""One trial: the state machine that turns the environment's observations into actors'
observations, the actors' actions into action sets, and every tick into a datalog sample.

All the methods that react to the network are synchronous: they run to completion on the
event loop, so the trial's state never changes in the middle of one. Sends go through each
stream's Outbox; only initialisation and the end handshake are coroutines.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import deque
from collections.abc import Coroutine
from typing import TYPE_CHECKING, Any

from cogment.api import common_pb2, environment_pb2, orchestrator_pb2

from mtasp.embedded.orchestrator.actor_link import (
    ActorInitError,
    ActorLink,
    ClientActorLink,
    ServiceActorLink,
)
from mtasp.embedded.orchestrator.datalog_link import DatalogLink, Sample
from mtasp.embedded.orchestrator.environment_link import EnvironmentInitError, EnvironmentLink
from mtasp.embedded.orchestrator.params import CheckedParams
from mtasp.embedded.orchestrator.routing import resolve_receivers

if TYPE_CHECKING:
    from mtasp.embedded.orchestrator.server import Orchestrator

log = logging.getLogger("mtasp.orchestrator")

UNKNOWN, INITIALIZING, PENDING, RUNNING, TERMINATING, ENDED = range(6)
_STATE_NAMES = ("unknown", "initializing", "pending", "running", "terminating", "ended")
# state -> the states it may move to (ENDED is always allowed: a hard end)
_NEXT_STATES = {UNKNOWN: {INITIALIZING}, INITIALIZING: {PENDING}, PENDING: {RUNNING},
                RUNNING: {TERMINATING}, TERMINATING: {TERMINATING}, ENDED: set()}
_NO_LIMIT = 2**63
ENV_LAST_ACK_TIMEOUT_S = 60.0
ACTOR_LAST_ACK_TIMEOUT_S = 30.0
STREAM_RELEASE_TIMEOUT_S = 5.0
NORMAL = common_pb2.NORMAL
EnvInput = environment_pb2.EnvRunTrialInput
Observation = common_pb2.Observation


class RequiredActorsUnavailableError(Exception):
    pass


class Trial:
    """A trial from StartTrial to ENDED; see the protocol notes for the message orders."""

    def __init__(self, orchestrator: Orchestrator, trial_id: str, user_id: str) -> None:
        self.orchestrator = orchestrator
        self.id = trial_id
        self.user_id = user_id
        self.params = common_pb2.TrialParams()
        self.state = UNKNOWN
        self.tick_id = 0
        self.start_ns = time.time_ns()
        self.end_ns = 0
        self.last_activity = time.monotonic()
        self.max_steps = _NO_LIMIT
        self.max_inactivity_s = 0.0
        self.nb_buffered = 2
        self.end_requested = False
        self.env: EnvironmentLink | None = None
        self.actors: list[ActorLink] = []
        self.index_by_name: dict[str, int] = {}
        self.datalog: DatalogLink | None = None
        self.samples: deque[Sample] = deque()
        self._round_open = False
        self._pending: set[int] = set()
        self._timers: list[asyncio.TimerHandle] = []
        self._tick_started = 0.0
        self._tasks: set[asyncio.Task] = set()
        self._set_state(INITIALIZING)

    # ---- start -------------------------------------------------------------------------
    def start(self, checked: CheckedParams) -> None:
        """Open the datalog, create sample 0, go PENDING and initialise in the background."""
        params = self.params = checked.params
        self.max_steps = params.max_steps or _NO_LIMIT
        self.max_inactivity_s = float(params.max_inactivity)
        self.nb_buffered = params.nb_buffered_ticks
        channels = self.orchestrator.channels
        if checked.datalog is not None:
            self.datalog = DatalogLink(self.id, self.user_id, params, channels.get(checked.datalog))
        self.env = env = EnvironmentLink(self, channels.get(checked.environment))
        for index, (actor_params, endpoint) in enumerate(zip(params.actors, checked.actors, strict=True)):
            if endpoint.address is None:  # a client actor's slot
                link: ActorLink = ClientActorLink(self, index, actor_params)
            else:
                link = ServiceActorLink(self, index, actor_params, channels.get(endpoint.address))
            self.actors.append(link)
            self.index_by_name[link.name] = index
        self._new_sample()
        self._set_state(PENDING)
        self._spawn(self._initialise(env), "init")

    def _environment(self) -> EnvironmentLink:
        """The environment's link, which a trial has from :meth:`start` on."""
        if self.env is None:
            raise RuntimeError(f"trial {self.id} has not started: it has no environment yet")
        return self.env

    async def _initialise(self, env: EnvironmentLink) -> None:
        for actor in self.actors:
            if isinstance(actor, ServiceActorLink):
                self._spawn(actor.run(), f"actor {actor.name}")
        ready = await asyncio.gather(*(self._actor_ready(actor) for actor in self.actors))
        for actor, ok in zip(self.actors, ready, strict=True):
            if ok:
                continue
            if not actor.optional:
                log.error("trial %s: required actor [%s] failed to initialise", self.id, actor.name)
                self.terminate("Failed to initialize all actors")
                return
            actor.disengage("init failed or timed out")
        if self.state == ENDED:
            return
        env_ready = asyncio.get_running_loop().create_future()
        self._spawn(env.run(env_ready), "environment")
        try:
            await env_ready
        except EnvironmentInitError as error:
            log.error("trial %s: failed to initialize environment [%s]", self.id, error)
            self.terminate("Failed to initialize environment")

    @staticmethod
    async def _actor_ready(actor: ActorLink) -> bool:
        timeout = actor.params.initial_connection_timeout or None
        try:
            await asyncio.wait_for(asyncio.shield(actor.init_done), timeout)
        except (ActorInitError, TimeoutError) as error:
            log.info("actor [%s] init: %r", actor.name, error)
            return False
        return True

    def client_slot(self, actor_name: str, actor_class: str) -> ClientActorLink:
        """The client slot a joining actor takes; ValueError says why there is none."""
        if self.state != PENDING:
            raise ValueError(f"Wrong trial state for actor to join [{self.state}]")
        if actor_name:
            index = self.index_by_name.get(actor_name)
            if index is None:
                raise ValueError(f"Actor name unknown: [{actor_name}]")
            candidate = self.actors[index]
            if actor_class and candidate.actor_class != actor_class:
                raise ValueError(f"Actor does not match requested class: [{actor_class}] vs "
                                 f"[{candidate.actor_class}]")
            if not isinstance(candidate, ClientActorLink):
                raise ValueError("Actor is not a 'client' type actor")
        elif actor_class:
            free = [a for a in self.actors if isinstance(a, ClientActorLink) and a.actor_class == actor_class
                    and not a.joined and not a.disengaged]
            if not free:
                raise ValueError(f"Could not find suitable actor of class [{actor_class}] to join")
            candidate = free[0]
        else:
            raise ValueError("Must specify either actor name or actor class")
        if candidate.joined:
            raise ValueError("Actor has already joined or is not participating in trial")
        if candidate.disengaged:
            raise ValueError("Actor has been removed from the trial (probably due to timeout)")
        return candidate

    # ---- ticks -------------------------------------------------------------------------
    def env_observed(self, observations: environment_pb2.ObservationSet, last: bool) -> None:
        """An observation set: open its tick, send it to the actors (final if ``last``)."""
        self.last_activity = time.monotonic()
        if self.state < PENDING or self.state == ENDED:
            return
        expected = self.tick_id + 1 if self.state >= RUNNING else self.tick_id
        if observations.tick_id not in (-1, expected):
            problem = f"Environment sent observations for tick [{observations.tick_id}] at tick [{expected}]"
            if "bad_tick" in self.orchestrator.extensions:
                self.terminate(problem)
            else:  # official: the set is dropped, the trial waits (max_inactivity ends it)
                log.error("trial %s: %s; ignored", self.id, problem)
            return
        if self.state >= RUNNING:
            self.tick_id += 1
            self._new_sample()
        else:
            self._set_state(RUNNING)
            self.samples[-1].timestamp = time.time_ns()
        self.samples[-1].observations = observations
        if last:
            log.info("trial %s: the environment ended the trial at tick %d", self.id, self.tick_id)
            self._special_event("Evironment ended trial")  # sic: the official text
            self._dispatch_observations(observations, True)
            self._finish()
            return
        self._open_round()
        if self.state == ENDED:
            return
        self._dispatch_observations(observations, False)
        self._balance_samples()
        if not self._pending:
            self._process_actions()

    def _open_round(self) -> None:
        self._round_open = True
        self._pending = {actor.index for actor in self.actors if not actor.disengaged}
        loop = asyncio.get_running_loop()
        for actor in self.actors:
            timeout = actor.params.response_timeout
            if timeout > 0 and not actor.disengaged:
                self._timers.append(loop.call_later(timeout, self._response_timed_out, actor.index,
                                                    self.tick_id))

    def _dispatch_observations(self, observations: environment_pb2.ObservationSet, last: bool) -> None:
        contents = observations.observations
        actors_map = observations.actors_map
        timestamp = observations.timestamp
        tick_id = self.tick_id
        try:
            for index, actor in enumerate(self.actors):
                content = contents[actors_map[index]]
                actor.dispatch_tick(Observation(tick_id=tick_id, timestamp=timestamp, content=content), last)
        except IndexError:
            self.terminate(f"Environment observation set does not map all {len(self.actors)} actors")

    def actor_acted(self, actor: ActorLink, action: common_pb2.Action) -> None:
        """An action: the first one per actor and tick counts, if its round is still open."""
        self.last_activity = time.monotonic()
        if action.tick_id not in (-1, self.tick_id) or not self._round_open:
            log.debug("trial %s: actor [%s] action for tick [%d] dropped (tick %d)", self.id,
                      actor.name, action.tick_id, self.tick_id)
            return
        actions = self.samples[-1].actions
        if actions[actor.index] is not None:
            log.warning("trial %s: actor [%s] acted twice at tick %d; the first action is used",
                        self.id, actor.name, self.tick_id)
            return
        actions[actor.index] = action
        self._pending.discard(actor.index)
        if not self._pending:
            self._process_actions()

    def _response_timed_out(self, index: int, tick_id: int) -> None:
        if self._round_open and tick_id == self.tick_id and index in self._pending:
            log.info("trial %s: actor [%s] did not act in time at tick %d", self.id,
                     self.actors[index].name, tick_id)
            self._pending.discard(index)
            if not self._pending:
                self._process_actions()

    def actor_disengaged(self, actor: ActorLink) -> None:
        """An actor left (stream ended, init failed): it is missing from every later round."""
        if self.state >= TERMINATING:
            return
        if self.samples:
            self.samples[-1].actions[actor.index] = None
        self._pending.discard(actor.index)
        if self._round_open and not self._pending:
            self._process_actions()

    def _process_actions(self) -> None:
        """Every engaged actor acted (or timed out): send the action set, maybe the last one."""
        self._round_open = False
        self._cancel_timers()
        last = self.tick_id >= self.max_steps or self.end_requested
        if last:
            self._set_state(TERMINATING)
            if not self.end_requested:
                self._special_event("Maximum number of steps reached")
        try:
            message = self._action_set()
        except RequiredActorsUnavailableError as error:
            self.terminate(f"Action processing requirement failure [{error}]")
            return
        self._environment().dispatch_actions(message, last)
        now = time.perf_counter()
        if self._tick_started:
            self.orchestrator.prometheus.tick_duration.observe(now - self._tick_started)
        self._tick_started = now

    def _action_set(self) -> environment_pb2.EnvRunTrialInput:
        sample = self.samples[-1]
        message = EnvInput(state=NORMAL)
        action_set = message.action_set
        action_set.tick_id = self.tick_id
        action_set.timestamp = time.time_ns()
        contents: list[bytes] = []
        missing_required = []
        for index, actor in enumerate(self.actors):
            action = sample.actions[index]
            if action is not None:
                contents.append(action.content)
                continue
            if not actor.optional:
                missing_required.append(actor.name)
            if actor.default_action is not None:
                contents.append(actor.default_action)
                sample.default_actors.append(index)
            else:
                contents.append(b"")
                action_set.unavailable_actors.append(index)
                sample.unavailable_actors.append(index)
        if missing_required:
            raise RequiredActorsUnavailableError(f"Required actors [{', '.join(missing_required)}] "
                                            f"unavailable at tick [{self.tick_id}]")
        action_set.actions.extend(contents)
        return message

    # ---- rewards and messages ------------------------------------------------------------
    def reward_received(self, sender: str, reward: common_pb2.Reward) -> None:
        """Route a current-tick reward to its actors; log every reward in its tick's sample."""
        if self.state < PENDING or self.state == ENDED:
            return
        current = self.tick_id
        tick_id = reward.tick_id
        for source in reward.sources:
            source.sender_name = sender
        if tick_id in (-1, current):
            tick_id = current
            receivers = resolve_receivers(reward.receiver_name, self.actors, self.index_by_name)
            if not receivers:
                log.error("trial %s: unknown reward receiver [%s] from [%s]", self.id,
                          reward.receiver_name, sender)
            for index in receivers:
                for source in reward.sources:
                    self.actors[index].add_reward_source(source, current)
        if tick_id < 0 or tick_id > current:
            log.error("trial %s: reward from [%s] for invalid tick [%d] (current %d)", self.id, sender,
                      tick_id, current)
            return
        self._log_reward(tick_id, reward)

    def _log_reward(self, tick_id: int, reward: common_pb2.Reward) -> None:
        for sample in reversed(self.samples):
            if sample.tick_id == tick_id:
                sample.rewards.append(reward)
                return
        if self.datalog is not None:  # its sample is gone: log it on its own
            sample = Sample(tick_id, time.time_ns(), 0, out_of_sync=True)
            sample.special_events.append("Out of sync reward")
            sample.rewards.append(reward)
            self.datalog.add(sample)

    def message_received(self, sender: str, message: common_pb2.Message) -> None:
        """Deliver a message now, with the current tick and the concrete receiver name."""
        if self.state < PENDING or self.state == ENDED:
            return
        if message.tick_id not in (-1, self.tick_id):
            log.error("trial %s: invalid message tick [%d] from [%s] (current %d)", self.id,
                      message.tick_id, sender, self.tick_id)
            return
        message.sender_name = sender
        env = self._environment()
        if message.receiver_name == env.name:
            env.send_message(message, self.tick_id)
        else:
            receivers = resolve_receivers(message.receiver_name, self.actors, self.index_by_name)
            if not receivers:
                log.error("trial %s: unknown message receiver [%s] from [%s]", self.id,
                          message.receiver_name, sender)
            for index in receivers:
                self.actors[index].send_message(message, self.tick_id)
        if self.samples:
            self.samples[-1].messages.append(message)

    # ---- ends --------------------------------------------------------------------------
    def request_end(self) -> None:
        """Soft terminate: the next completed action round is the last."""
        self._special_event("End requested")
        self.end_requested = True

    def _finish(self) -> None:
        """The final observations went out: wait for the LAST_ACKs, then END everyone."""
        if self.state == ENDED:
            return
        self._set_state(TERMINATING)
        self._spawn(self._finalise(), "finish")

    async def _finalise(self) -> None:
        env_ok = await _wait(self._environment().last_ack, ENV_LAST_ACK_TIMEOUT_S)
        if env_ok:
            engaged = [actor for actor in self.actors if not actor.disengaged]
            acks = await asyncio.gather(*(_wait(a.last_ack, ACTOR_LAST_ACK_TIMEOUT_S) for a in engaged))
            for actor, ok in zip(engaged, acks, strict=True):
                if not ok:
                    log.error("trial %s: actor [%s] last ack failed [timed out]", self.id, actor.name)
        if self.state == ENDED:  # hard-terminated meanwhile
            return
        details = "" if env_ok else "Environment failed to end properly"
        self._end_streams(details)
        self._set_state(ENDED)

    def terminate(self, details: str) -> None:
        """Hard end: END (with ``details``) to the environment and every actor, then ENDED."""
        if self.state == ENDED:
            return
        if self.state >= RUNNING:
            self._set_state(TERMINATING)
        self._special_event(f"Forced termination: {details}")
        log.info("trial %s: hard termination at tick %d [%s]", self.id, self.tick_id, details)
        current = asyncio.current_task()
        for task in list(self._tasks):
            if task is not current and task.get_name().endswith(("init", "finish")):
                task.cancel()
        self._end_streams(details)
        self._set_state(ENDED)

    def environment_lost(self, details: str) -> None:
        if self.state == ENDED:
            return
        if "environment_disconnect" in self.orchestrator.extensions:
            self.terminate(details)
        else:  # official: logged only; the trial is left to max_inactivity
            log.error("trial %s: %s", self.id, details)

    def _end_streams(self, details: str) -> None:
        self._round_open = False
        self._cancel_timers()
        if self.env is not None:
            self.env.end(details)
        for actor in self.actors:
            actor.end(details)
        self._spawn(self._release_streams(), "release")

    async def _release_streams(self) -> None:
        links = [link for link in (self.env, *self.actors) if link is not None]
        await asyncio.gather(*(link.closed() for link in links), return_exceptions=True)
        if self.datalog is not None:
            await self.datalog.close()
        # The peers close their side once they read END; wait for that (boundedly), so that
        # cancelling never cuts a stream before END has reached the other end.
        current = asyncio.current_task()
        readers = [task for task in self._tasks if task is not current]
        if readers:
            await asyncio.wait(readers, timeout=STREAM_RELEASE_TIMEOUT_S)
        for task in readers:
            task.cancel()
        for link in links:
            link.cancel()
        if self.datalog is not None:
            self.datalog.cancel()

    # ---- samples and state ---------------------------------------------------------------
    def _new_sample(self) -> None:
        if self.samples:
            self.samples[-1].state = self.state
        self.samples.append(Sample(self.tick_id, time.time_ns(), len(self.actors)))

    def _balance_samples(self) -> None:
        samples = self.samples
        if self.datalog is None:
            while len(samples) > 1:
                samples.popleft()
            return
        while len(samples) >= self.nb_buffered:
            self.datalog.add(samples.popleft())

    def _flush_samples(self) -> None:
        if self.samples:
            self.samples[-1].state = self.state
        if self.datalog is not None:
            for sample in self.samples:
                self.datalog.add(sample)
        self.samples.clear()

    def _special_event(self, description: str) -> None:
        if self.samples:
            self.samples[-1].special_events.append(description)

    def _set_state(self, new_state: int) -> None:
        if new_state != ENDED and new_state not in _NEXT_STATES[self.state]:
            raise RuntimeError(f"Cannot switch trial state from [{_STATE_NAMES[self.state]}] to "
                               f"[{_STATE_NAMES[new_state]}]")
        if new_state == self.state:
            return
        self.state = new_state
        self.orchestrator.notify_watchers(self)
        if new_state == ENDED:
            self.end_ns = time.time_ns()
            self._flush_samples()
            self.orchestrator.prometheus.trial_ended(self)

    def _cancel_timers(self) -> None:
        for timer in self._timers:
            timer.cancel()
        self._timers.clear()

    def _spawn(self, coroutine: Coroutine[Any, Any, None], name: str) -> None:
        task = asyncio.get_running_loop().create_task(coroutine, name=f"trial {self.id} {name}")
        self._tasks.add(task)
        task.add_done_callback(self._task_done)

    def _task_done(self, task: asyncio.Task) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            log.error("trial %s: task %s failed", self.id, task.get_name(), exc_info=task.exception())
            self.terminate(f"Internal failure [{task.exception()!r}]")

    # ---- queries -----------------------------------------------------------------------
    @property
    def tasks(self) -> list[asyncio.Task]:
        """The trial's background tasks still running (initialisation, end, stream release)."""
        return list(self._tasks)

    def is_stale(self) -> bool:
        if self.state == ENDED or self.max_inactivity_s <= 0:
            return False
        stale = time.monotonic() - self.last_activity > self.max_inactivity_s
        if stale:
            self._special_event("Stale trial")
        return stale

    def fill_info(self, info: orchestrator_pb2.TrialInfo, with_observation: bool, with_actors: bool) -> None:
        info.trial_id = self.id
        info.state = self.state
        info.tick_id = self.tick_id
        info.properties.update(self.params.properties)
        if self.env is not None:
            info.env_name = self.env.name
        info.trial_duration = (self.end_ns or time.time_ns()) - self.start_ns
        if with_actors and self.state >= PENDING:
            for actor in self.actors:
                info.actors_in_trial.add(name=actor.name, actor_class=actor.actor_class)
        if with_observation and self.samples and self.samples[-1].observations is not None:
            info.tick_id = self.samples[-1].tick_id
            info.latest_observation.CopyFrom(self.samples[-1].observations)


async def _wait(event: asyncio.Event, timeout: float) -> bool:
    try:
        await asyncio.wait_for(event.wait(), timeout)
    except TimeoutError:
        return False
    return True
