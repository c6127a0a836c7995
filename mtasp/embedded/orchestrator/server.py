"""The orchestrator: the trials it holds, their garbage collection, watchers and channels."""

from __future__ import annotations

import asyncio
import logging
import time
import uuid

import grpc
from cogment.api import common_pb2, directory_pb2, hooks_pb2, hooks_pb2_grpc, orchestrator_pb2

from mtasp.embedded.directory.client import DirectoryClient
from mtasp.embedded.orchestrator.discovery import resolve, resolve_trial
from mtasp.embedded.orchestrator.params import Endpoint, ParamsError, check_params, resolve_endpoint
from mtasp.embedded.orchestrator.prometheus import PrometheusMetrics
from mtasp.embedded.orchestrator.trial import ENDED, Trial

log = logging.getLogger("mtasp.orchestrator")

# The largest gRPC message accepted on any stream (gRPC's own default, made explicit): an
# environment or actor sending more gets its stream failed with RESOURCE_EXHAUSTED.
MAX_MESSAGE_BYTES = 4 * 1024 * 1024
GRPC_OPTIONS = (("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
                ("grpc.max_send_message_length", MAX_MESSAGE_BYTES))
HOOK_TIMEOUT_S = 30.0
STALE_SWEEP_PERIOD_S = 1.0
COGMENT_VERSION = "2.22.0"  # the official orchestrator release this one follows


class StartTrialError(Exception):
    """StartTrial is refused; the message is what the official orchestrator would say."""


class ChannelPool:
    """One channel per address, shared by every trial (gRPC multiplexes their streams)."""

    def __init__(self) -> None:
        self._channels: dict[str, grpc.aio.Channel] = {}

    def get(self, address: str) -> grpc.aio.Channel:
        channel = self._channels.get(address)
        if channel is None:
            channel = self._channels[address] = grpc.aio.insecure_channel(address, options=GRPC_OPTIONS)
        return channel

    async def close(self) -> None:
        await asyncio.gather(*(channel.close() for channel in self._channels.values()))
        self._channels.clear()


class Watcher:
    """One WatchTrials stream: its filter and the entries waiting to be written."""

    def __init__(self, request: orchestrator_pb2.TrialListRequest) -> None:
        self.states = frozenset(request.filter)
        self.full_info = request.full_info
        self.queue: asyncio.Queue[orchestrator_pb2.TrialListEntry] = asyncio.Queue()

    def entry(self, trial: Trial) -> orchestrator_pb2.TrialListEntry | None:
        if self.states and trial.state not in self.states:
            return None
        entry = orchestrator_pb2.TrialListEntry()
        if self.full_info:
            trial.fill_info(entry.info, False, False)
        else:
            entry.trial_id = trial.id
            entry.state = trial.state
        return entry


class Orchestrator:
    """Holds the trials; the gRPC services (lifecycle.py, client_actors.py) call into it."""

    def __init__(self, default_params: common_pb2.TrialParams, pre_trial_hooks: list[str],
                 gc_frequency: int = 10, prometheus: PrometheusMetrics | None = None,
                 directory: DirectoryClient | None = None, extensions: frozenset[str] = frozenset()) -> None:
        self.default_params = default_params
        self.directory = directory
        self.extensions = extensions  # names from extensions.py; none: the official behaviour
        self.hooks = [_hook_endpoint(url) for url in pre_trial_hooks]
        self.gc_frequency = max(1, gc_frequency)
        self._gc_countdown = self.gc_frequency
        self.prometheus = prometheus or PrometheusMetrics()
        self.channels = ChannelPool()
        self.trials: dict[str, Trial] = {}
        self.watchers: list[Watcher] = []
        self._sweeper: asyncio.Task | None = None

    def start(self) -> None:
        if "stale_sweep" in self.extensions:
            self._sweeper = asyncio.get_running_loop().create_task(self._sweep_stale())

    async def start_trial(self, request: orchestrator_pb2.TrialStartRequest, user_id: str) -> str:
        """Start a trial and return its id, or "" when the requested id is taken."""
        trial_id = request.trial_id_requested or str(uuid.uuid4())
        if trial_id in self.trials:
            log.warning("start of trial [%s] by user [%s] refused: the id is taken", trial_id, user_id)
            return ""
        self._collect_garbage_maybe()
        trial = self.trials[trial_id] = Trial(self, trial_id, user_id)
        self.prometheus.trials_started.inc()
        self.prometheus.trials_known.set(len(self.trials))
        try:
            if request.HasField("params"):
                params = common_pb2.TrialParams()
                params.CopyFrom(request.params)
            else:
                params = common_pb2.TrialParams()
                params.CopyFrom(self.default_params)
                if request.HasField("config"):
                    params.trial_config.content = request.config.content
                params = await self._run_pre_trial_hooks(params, trial_id, user_id)
            trial.start(await resolve_trial(check_params(params), self.directory))
        except (ParamsError, StartTrialError) as error:
            if "clean_refusal" in self.extensions:
                # A refused trial leaves no trace but its ENDED notice: its id may be used again.
                del self.trials[trial_id]
                trial.terminate(str(error))
            # Official: it stays INITIALIZING, holding its id, until the orchestrator stops.
            raise StartTrialError(str(error)) from None
        log.info("trial [%s] started", trial_id)
        return trial_id

    async def _run_pre_trial_hooks(self, params: common_pb2.TrialParams, trial_id: str,
                                   user_id: str) -> common_pb2.TrialParams:
        hook_params = hooks_pb2.PreTrialParams(params=params)
        for endpoint in self.hooks:
            try:
                resolved = await resolve(endpoint, self.directory, "Pre-trial hook")
            except ParamsError as error:
                raise StartTrialError(str(error)) from None
            if resolved.address is None:
                raise StartTrialError("Pre-trial hook endpoint resolved to 'client'")
            stub = hooks_pb2_grpc.TrialHooksSPStub(self.channels.get(resolved.address))
            try:
                hook_params = await stub.OnPreTrial(
                    hook_params, metadata=(("trial-id", trial_id), ("user-id", user_id)),
                    timeout=HOOK_TIMEOUT_S if "hook_deadline" in self.extensions else None)
            except grpc.aio.AioRpcError as error:
                raise StartTrialError(f"Pre-trial hook failure [{error.details()}]") from None
        return hook_params.params

    def _collect_garbage_maybe(self) -> None:
        self._gc_countdown -= 1
        if self._gc_countdown > 0:
            return
        self._gc_countdown = self.gc_frequency
        started = time.perf_counter()
        ended = [trial_id for trial_id, trial in self.trials.items() if trial.state == ENDED]
        for trial_id in ended:
            del self.trials[trial_id]
        self._terminate_stale()
        self.prometheus.gc_duration.observe(time.perf_counter() - started)
        self.prometheus.trials_known.set(len(self.trials))
        log.debug("garbage collection: %d ended trials purged", len(ended))

    def _terminate_stale(self) -> None:
        for trial in [trial for trial in self.trials.values() if trial.is_stale()]:
            trial.terminate("The trial was inactive for too long")

    async def _sweep_stale(self) -> None:
        # The official orchestrator looks for stale trials only when a trial starts (extension
        # stale_sweep): checking every second ends an idle trial on time even when none starts.
        while True:
            await asyncio.sleep(STALE_SWEEP_PERIOD_S)
            self._terminate_stale()

    def watchers_add(self, request: orchestrator_pb2.TrialListRequest) -> Watcher:
        """A new watcher, its queue already holding every known trial that matches."""
        watcher = Watcher(request)
        for trial in self.trials.values():
            entry = watcher.entry(trial)
            if entry is not None:
                watcher.queue.put_nowait(entry)
        self.watchers.append(watcher)
        return watcher

    def notify_watchers(self, trial: Trial) -> None:
        for watcher in self.watchers:
            entry = watcher.entry(trial)
            if entry is not None:
                watcher.queue.put_nowait(entry)

    async def shutdown(self, details: str = "Orchestrator shutting down", timeout: float = 5.0) -> None:
        """Hard-end every trial, give the END messages a moment to leave, close channels."""
        if self._sweeper is not None:
            self._sweeper.cancel()
        for trial in list(self.trials.values()):
            trial.terminate(details)
        pending = [task for trial in self.trials.values() for task in trial.tasks]
        if pending:
            await asyncio.wait(pending, timeout=timeout)
        await self.channels.close()
        if self.directory is not None:
            await self.directory.close()


def _hook_endpoint(url: str) -> Endpoint:
    """A hook's endpoint; a discovery one is inquired at each trial start (see discovery.py)."""
    try:
        endpoint = resolve_endpoint(url)
    except ParamsError as error:
        raise ParamsError(f"Pre-trial hook endpoint error: [{error}]") from None
    if endpoint.is_client:
        raise ParamsError("Pre-trial hook endpoint resolved to 'client'")
    if endpoint.query is not None:
        return Endpoint(None, endpoint.query.with_context(directory_pb2.PRE_HOOK_SERVICE))
    return endpoint


def version_info() -> common_pb2.VersionInfo:
    from mtasp import __version__

    info = common_pb2.VersionInfo()
    info.versions.add(name="cogment", version=COGMENT_VERSION)
    info.versions.add(name="mtasp-orchestrator", version=__version__)
    return info


def status_reply(request: common_pb2.StatusRequest) -> common_pb2.StatusReply:
    reply = common_pb2.StatusReply()
    for name in request.names:
        if name == "*" or "overall_load" in name:
            reply.statuses["overall_load"] = "0"
        if name == "*":
            break
    return reply
