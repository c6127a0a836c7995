"""Ticks per second through the embedded orchestrator, against a direct gRPC stream.

Measures, side by side in one run, with tiny payloads (a few bytes per observation/action):
  1. one trial (one SDK environment, one SDK service actor) through the orchestrator;
  2. the same SDK actor driven over one direct bidi stream (ServiceActorSP.RunTrial) by a
     minimal environment loop, with no orchestrator: one round trip per tick;
  3. the aggregate rate of 8 concurrent trials through the orchestrator;
  4. the floor of any orchestrator written on Python's grpc.aio: a bare echo server (raw
     bytes, no protobuf, no logic) on 8 concurrent bidi streams. Its CPU per echoed message
     is one read and one write; a tick through an orchestrator is two of each (the
     observation in from the environment and out to the actor, the action back), so twice
     that is the CPU per tick below which no grpc.aio relay can go on this machine;
  5. (2)'s stream through a bare relay (raw bytes forwarded both ways, no protobuf, no logic):
     the cost per tick of one more hop on grpc.aio, the floor for (1) against (2);
  6. one trial through the orchestrator as in (1), with (2)'s minimal environment loop in
     place of the SDK environment: a bare ``EnvironmentSP.RunTrial`` server in its own process.
     (1) pays for the SDK's environment session on every tick and (2) does not; (6) has the
     same two ends as (2) and (5), so (6) against (2) is the orchestrator's own cost per tick,
     and (6) against (5) what its protobuf handling and trial logic add to a bare relay.
Each process is separate (orchestrator, SDK env+actor app, echo server, bare relay, minimal
environment, this driver), as in production.

The six alternate in rounds (``--rounds``), so that load from other processes falls on all
six alike.

Usage: .venv/bin/python benchmarks/trial_loop.py [--steps 2000] [--trials 8] [--rounds 4] [--json FILE]
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import cogment  # noqa: E402
import grpc  # noqa: E402
import psutil  # noqa: E402
from cogment.api import agent_pb2_grpc, common_pb2, environment_pb2  # noqa: E402
from common import write_json  # noqa: E402

from mtasp.spec import cog_settings, pb  # noqa: E402
from tests.helpers.services import ServiceProcess, free_port, port_open, python_script  # noqa: E402

# Issue 11's targets: a tick through the orchestrator costs at most 2x a direct stream's (two hops
# against one), and the orchestrator spends at most 0.2 ms of CPU per tick with 8 concurrent trials.
COST_TARGET = 2.0
CPU_TARGET_MS = 0.2


async def _bench_environment(session):
    session.start([("*", pb.Observation(step=0))])
    async for event in session.all_events():
        if not event.actions:
            continue
        observation = [("*", pb.Observation(step=event.actions[0].tick_id + 1))]
        if event.type == cogment.EventType.ENDING:
            session.end(observation)
        else:
            session.produce_observations(observation)


async def _bench_actor(session):
    session.start()
    action = pb.Action(values=b"a")
    async for event in session.all_events():
        if event.observation and event.type == cogment.EventType.ACTIVE:
            session.do_action(action)


async def serve_app(port: int) -> None:
    context = cogment.Context(cog_settings=cog_settings, user_id="bench", prometheus_registry=None)
    context.register_environment(_bench_environment, "bench")
    context.register_actor(_bench_actor, "bench", ["student"])
    await context.serve_all_registered(cogment.ServedEndpoint(port=port))


ECHO_RUN = "/bench.Echo/Run"
ENV_RUN_TRIAL = "/cogmentAPI.EnvironmentSP/RunTrial"
ACTOR_RUN_TRIAL = "/cogmentAPI.ServiceActorSP/RunTrial"


async def _serve_stream(port: int, method: str, handler, request_type=None, response_type=None) -> None:
    """Serve one bidi-stream ``method`` ("/Service/Method") on ``port``: raw bytes in and out,
    or the protobuf messages ``request_type`` in and ``response_type`` out."""
    service, name = method.strip("/").split("/")
    codec = {} if request_type is None else {"request_deserializer": request_type.FromString,
                                             "response_serializer": response_type.SerializeToString}
    server = grpc.aio.server()
    server.add_generic_rpc_handlers((grpc.method_handlers_generic_handler(
        service, {name: grpc.stream_stream_rpc_method_handler(handler, **codec)}),))
    server.add_insecure_port(f"127.0.0.1:{port}")
    await server.start()
    await server.wait_for_termination()


async def serve_echo(port: int) -> None:
    """(4): a bidi stream that writes back every message it reads, bytes in and bytes out."""
    async def echo(requests, context):
        async for message in requests:
            yield message

    await _serve_stream(port, ECHO_RUN, echo)


async def serve_relay(port: int, upstream: str) -> None:
    """(5): every RunTrial stream forwarded to ``upstream`` as raw bytes, both ways."""
    channel = grpc.aio.insecure_channel(upstream.removeprefix("grpc://"))
    forward = channel.stream_stream(ACTOR_RUN_TRIAL)

    async def relay(requests, context):
        call = forward(metadata=tuple((m.key, m.value) for m in context.invocation_metadata()))

        async def pump() -> None:
            async for message in requests:
                await call.write(message)
            await call.done_writing()

        pumping = asyncio.create_task(pump())
        async for reply in call:
            yield reply
        await pumping

    await _serve_stream(port, ACTOR_RUN_TRIAL, relay)


async def serve_minimal_environment(port: int) -> None:
    """(6): the environment end of (2)'s loop on ``EnvironmentSP.RunTrial``: init, one observation
    set per action set, and the end handshake (LAST in, final observations and LAST_ACK out)."""
    output = environment_pb2.EnvRunTrialOutput

    def observations(tick: int) -> environment_pb2.EnvRunTrialOutput:
        reply = output(state=common_pb2.NORMAL)
        reply.observation_set.tick_id = tick
        reply.observation_set.observations.append(pb.Observation(step=tick).SerializeToString())
        reply.observation_set.actors_map.append(0)
        return reply

    async def run_trial(requests, context):
        ending = False
        async for request in requests:
            state = request.state
            if state == common_pb2.NORMAL and request.HasField("action_set"):
                yield observations(request.action_set.tick_id + 1)
                if ending:
                    yield output(state=common_pb2.LAST_ACK)
            elif state == common_pb2.NORMAL and request.HasField("init_input"):
                yield output(state=common_pb2.NORMAL, init_output=environment_pb2.EnvInitialOutput())
                yield observations(0)
            elif state == common_pb2.LAST:
                ending = True
            elif state == common_pb2.HEARTBEAT:
                yield output(state=common_pb2.HEARTBEAT)
            elif state == common_pb2.END:
                return

    await _serve_stream(port, ENV_RUN_TRIAL, run_trial, environment_pb2.EnvRunTrialInput, output)


async def echo_streams(endpoint: str, streams: int, steps: int) -> None:
    """``streams`` concurrent bidi streams of ``steps`` echoed messages each (a tick's size)."""
    async with grpc.aio.insecure_channel(endpoint.removeprefix("grpc://")) as channel:
        run = channel.stream_stream(ECHO_RUN)

        async def one() -> None:
            call = run()
            for _ in range(steps):
                await call.write(b"observation-or-action")
                await call.read()
            await call.done_writing()

        await asyncio.gather(*(one() for _ in range(streams)))


def _params(app: str, steps: int, environment: str | None = None) -> cogment.TrialParameters:
    """One trial of ``steps`` ticks: the app's actor, and the app's environment unless another
    ``environment`` endpoint is given."""
    raw = common_pb2.TrialParams(max_steps=steps)
    raw.environment.endpoint = environment or app
    raw.environment.implementation = "bench"
    raw.actors.add(name="a", actor_class="student", endpoint=app, implementation="bench")
    return cogment.TrialParameters(cog_settings, raw_params=raw)


async def through_orchestrator(orchestrator: str, app: str, steps: int, trials: int,
                               environment: str | None = None) -> float:
    """Aggregate ticks/s of ``trials`` concurrent trials of ``steps`` ticks each."""
    context = cogment.Context(cog_settings=cog_settings, user_id="bench", prometheus_registry=None)
    controller = context.get_controller(cogment.Endpoint(orchestrator))
    ids = {f"bench-{time.monotonic_ns()}-{i}" for i in range(trials)}
    ended = asyncio.Event()

    async def watch() -> None:
        remaining = set(ids)
        async for info in controller.watch_trials([cogment.TrialState.ENDED]):
            remaining.discard(info.trial_id)
            if not remaining:
                ended.set()
                return
    watcher = asyncio.create_task(watch())
    await asyncio.sleep(0.2)  # the watch stream is open before the first trial can end
    started = time.perf_counter()
    await asyncio.gather(*(controller.start_trial(trial_id_requested=i,
                                                  trial_params=_params(app, steps, environment))
                           for i in ids))
    await asyncio.wait_for(ended.wait(), 600)
    elapsed = time.perf_counter() - started
    watcher.cancel()
    return trials * (steps + 1) / elapsed


async def direct_stream(app: str, steps: int) -> float:
    """Ticks/s of a minimal env loop talking straight to the SDK actor over one bidi stream."""
    async with grpc.aio.insecure_channel(app.removeprefix("grpc://")) as channel:
        call = agent_pb2_grpc.ServiceActorSPStub(channel).RunTrial(metadata=(("trial-id", "direct"),))
        init = common_pb2.ActorRunTrialInput(state=common_pb2.NORMAL)
        init.init_input.actor_name, init.init_input.actor_class = "a", "student"
        init.init_input.impl_name = "bench"
        await call.write(init)
        await call.read()  # init_output
        started = time.perf_counter()
        for tick in range(steps + 1):
            content = pb.Observation(step=tick).SerializeToString()
            await call.write(common_pb2.ActorRunTrialInput(
                state=common_pb2.NORMAL, observation=common_pb2.Observation(tick_id=tick, content=content)))
            reply = await call.read()
            assert reply.HasField("action"), reply
        elapsed = time.perf_counter() - started
        await call.write(common_pb2.ActorRunTrialInput(state=common_pb2.END))
        await call.done_writing()
        call.cancel()
    return (steps + 1) / elapsed


class CpuMeter:
    """CPU seconds used by a set of processes (to explain throughput on a small machine)."""

    def __init__(self, pids: dict[str, int]) -> None:
        self._processes = {name: psutil.Process(pid) for name, pid in pids.items()}
        self._start = self._read()

    def _read(self) -> dict[str, float]:
        def total(process: psutil.Process) -> float:
            times = process.cpu_times()
            children = sum(c.cpu_times().user + c.cpu_times().system for c in process.children(True))
            return times.user + times.system + children
        return {name: total(process) for name, process in self._processes.items()}

    def per_tick_ms(self, ticks: int) -> dict[str, float]:
        now = self._read()
        used = {name: 1000 * (now[name] - self._start[name]) / ticks for name in now}
        self._start = now
        return used


async def measure(args: argparse.Namespace, orchestrator: str, app: str, echo: str, relay: str,
                  minimal_env: str, pids: dict[str, int]) -> dict[str, float]:
    """(1)-(6) in ``args.rounds`` alternating rounds (so that a change of load between them
    falls on all six alike); rates and CPU per tick over all rounds, and each round's."""
    await through_orchestrator(orchestrator, app, 50, 1)  # warm up channels and imports
    await through_orchestrator(orchestrator, app, 50, 1, minimal_env)
    await direct_stream(app, 50)
    await echo_streams(echo, 1, 50)
    await direct_stream(relay, 50)
    steps = max(args.steps // args.rounds, 1)
    ticks = {"one": steps + 1, "direct": steps + 1, "relayed": steps + 1, "minimal": steps + 1,
             "many": args.trials * (steps // 2 + 1)}
    seconds = dict.fromkeys(ticks, 0.0)
    trial_processes = ["orchestrator", "env_and_actor_app"]
    cpu_ms = {f"{name}_{case}": 0.0 for name in trial_processes for case in ("one", "many")}
    floor_ms = 0.0
    relay_cpu_ms = orchestrator_minimal_cpu_ms = minimal_env_cpu_ms = 0.0
    rounds = []
    cpu = CpuMeter(pids)
    for _ in range(args.rounds):
        one = await through_orchestrator(orchestrator, app, steps, 1)
        used_one = cpu.per_tick_ms(ticks["one"])
        direct = await direct_stream(app, steps)
        cpu.per_tick_ms(1)
        relayed = await direct_stream(relay, steps)
        relay_cpu_ms += cpu.per_tick_ms(ticks["relayed"])["bare_relay"] / args.rounds
        minimal = await through_orchestrator(orchestrator, app, steps, 1, minimal_env)
        used_minimal = cpu.per_tick_ms(ticks["minimal"])
        many = await through_orchestrator(orchestrator, app, steps // 2, args.trials)
        used_many = cpu.per_tick_ms(ticks["many"])
        await echo_streams(echo, args.trials, steps // 2 + 1)
        floor = 2 * cpu.per_tick_ms(ticks["many"])["echo_server"]  # two echoes a tick
        floor_ms += floor / args.rounds
        for case, rate in (("one", one), ("direct", direct), ("relayed", relayed), ("minimal", minimal),
                           ("many", many)):
            seconds[case] += ticks[case] / rate
        for name in trial_processes:
            cpu_ms[f"{name}_one"] += used_one[name] / args.rounds
            cpu_ms[f"{name}_many"] += used_many[name] / args.rounds
        orchestrator_minimal_cpu_ms += used_minimal["orchestrator"] / args.rounds
        minimal_env_cpu_ms += used_minimal["minimal_environment"] / args.rounds
        rounds.append({"cost_per_tick_vs_direct": round(direct / one, 3),
                       "bare_relay_cost_per_tick_vs_direct": round(direct / relayed, 3),
                       "minimal_environment_cost_per_tick_vs_direct": round(direct / minimal, 3),
                       "orchestrator_cpu_ms_per_tick_concurrent": round(used_many["orchestrator"], 3),
                       "grpc_relay_floor_cpu_ms_per_tick": round(floor, 3)})
    one, direct, relayed, minimal, many = (args.rounds * ticks[case] / seconds[case]
                                           for case in ("one", "direct", "relayed", "minimal", "many"))
    figures: dict = {"orchestrator_ticks_per_s": one, "direct_stream_ticks_per_s": direct,
                     "orchestrator_cost_per_tick_vs_direct": direct / one,
                     "bare_relay_ticks_per_s": relayed,
                     "bare_relay_cost_per_tick_vs_direct": direct / relayed,
                     "cpu_ms_per_tick_bare_relay": relay_cpu_ms,
                     "minimal_environment_ticks_per_s": minimal,
                     "minimal_environment_cost_per_tick_vs_direct": direct / minimal,
                     "minimal_environment_cost_per_tick_vs_bare_relay": relayed / minimal,
                     "cpu_ms_per_tick_orchestrator_minimal_environment": orchestrator_minimal_cpu_ms,
                     "cpu_ms_per_tick_minimal_environment": minimal_env_cpu_ms,
                     f"concurrent_{args.trials}_ticks_per_s": many,
                     f"concurrent_{args.trials}_speedup_vs_one": many / one,
                     "cpu_count": psutil.cpu_count(), "load_average_1min": psutil.getloadavg()[0],
                     "grpc_relay_floor_cpu_ms_per_tick": floor_ms, "rounds": rounds}
    for name in trial_processes:
        figures[f"cpu_ms_per_tick_{name}_one_trial"] = cpu_ms[f"{name}_one"]
        figures[f"cpu_ms_per_tick_{name}_concurrent"] = cpu_ms[f"{name}_many"]
    return figures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="ticks per trial for (1) and (2)")
    parser.add_argument("--trials", type=int, default=8, help="concurrent trials for (3)")
    parser.add_argument("--rounds", type=int, default=4,
                        help="alternating rounds of (1), (2) and (3), each with STEPS / ROUNDS ticks")
    parser.add_argument("--json", type=Path, help="write the figures to this file")
    parser.add_argument("--profile", type=Path, help="run the orchestrator under cProfile, stats to FILE")
    parser.add_argument("--serve-app", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--serve-echo", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--serve-relay", nargs=2, metavar=("PORT", "UPSTREAM"), help=argparse.SUPPRESS)
    parser.add_argument("--serve-minimal-environment", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.rounds < 1 or args.steps < args.rounds:
        parser.error("--rounds must be >= 1 and at most --steps")
    if args.serve_app:
        asyncio.run(serve_app(args.serve_app))
        return 0
    if args.serve_echo:
        asyncio.run(serve_echo(args.serve_echo))
        return 0
    if args.serve_relay:
        asyncio.run(serve_relay(int(args.serve_relay[0]), args.serve_relay[1]))
        return 0
    if args.serve_minimal_environment:
        asyncio.run(serve_minimal_environment(args.serve_minimal_environment))
        return 0
    logs = Path(tempfile.mkdtemp(prefix="trial-loop-"))
    app_port, orch_port, echo_port, relay_port, env_port = (free_port() for _ in range(5))
    status = logs / "orchestrator.status"
    app = ServiceProcess("app", python_script(__file__, "--serve-app", str(app_port)), logs)
    profile = ["-m", "cProfile", "-o", str(args.profile)] if args.profile else []
    orchestrator_argv = [str(REPO / ".venv/bin/python"), *profile, str(REPO / ".venv/bin/mtasp"),
                         "services", "orchestrator",
                         f"--lifecycle_port={orch_port}", f"--actor_port={orch_port}",
                         f"--status_file={status}", "--log_level=warning"]
    orchestrator = ServiceProcess("orchestrator", orchestrator_argv, logs)
    echo = ServiceProcess("echo", python_script(__file__, "--serve-echo", str(echo_port)), logs)
    relay = ServiceProcess("relay", python_script(__file__, "--serve-relay", str(relay_port),
                                                  f"127.0.0.1:{app_port}"), logs)
    minimal_env = ServiceProcess("minimal-environment", python_script(
        __file__, "--serve-minimal-environment", str(env_port)), logs)
    services = (orchestrator, app, echo, relay, minimal_env)
    try:
        app.wait_ready(lambda: port_open(app_port))
        echo.wait_ready(lambda: port_open(echo_port))
        relay.wait_ready(lambda: port_open(relay_port))
        minimal_env.wait_ready(lambda: port_open(env_port))
        orchestrator.wait_ready(lambda: status.exists() and "R" in status.read_text())
        pids = {"orchestrator": orchestrator.pid, "env_and_actor_app": app.pid, "echo_server": echo.pid,
                "minimal_environment": minimal_env.pid, "bare_relay": relay.pid}
        ports = (orch_port, app_port, echo_port, relay_port, env_port)
        endpoints = [f"grpc://127.0.0.1:{port}" for port in ports]
        figures = asyncio.run(measure(args, *endpoints, pids))
    finally:
        for service in services:
            service.stop()
    figures["steps"] = args.steps
    print(f"(1) through the orchestrator, 1 trial : {figures['orchestrator_ticks_per_s']:8.0f} ticks/s")
    print(f"(2) direct bidi stream, no orchestrator: {figures['direct_stream_ticks_per_s']:8.0f} ticks/s")
    print(f"    cost per tick, (1) vs (2)          : {figures['orchestrator_cost_per_tick_vs_direct']:8.2f}x "
          f"(target <= {COST_TARGET}x)")
    print(f"(5) (2) through a bare relay           : {figures['bare_relay_ticks_per_s']:8.0f} ticks/s "
          f"= {figures['bare_relay_cost_per_tick_vs_direct']:.2f}x (2)'s cost per tick: the floor for (1); "
          f"relay CPU {figures['cpu_ms_per_tick_bare_relay']:.2f} ms a tick")
    print(f"(6) (1) with (2)'s minimal environment: "
          f"{figures['minimal_environment_ticks_per_s']:8.0f} ticks/s "
          f"= {figures['minimal_environment_cost_per_tick_vs_direct']:.2f}x (2)'s cost per tick, "
          f"{figures['minimal_environment_cost_per_tick_vs_bare_relay']:.2f}x (5)'s; orchestrator CPU "
          f"{figures['cpu_ms_per_tick_orchestrator_minimal_environment']:.2f} ms a tick")
    key = f"concurrent_{args.trials}"
    print(f"(3) {args.trials} concurrent trials, aggregate    : {figures[key + '_ticks_per_s']:8.0f} ticks/s "
          f"= {figures[key + '_speedup_vs_one']:.2f}x one trial")
    print("    CPU ms per tick (one trial / concurrent): " + ", ".join(
        f"{name} {figures[f'cpu_ms_per_tick_{name}_one_trial']:.2f} / "
        f"{figures[f'cpu_ms_per_tick_{name}_concurrent']:.2f}"
        for name in ("orchestrator", "env_and_actor_app"))
        + f"; {figures['cpu_count']} CPUs, load average {figures['load_average_1min']:.1f}")
    print(f"    orchestrator CPU per tick, {args.trials} concurrent trials: "
          f"{figures['cpu_ms_per_tick_orchestrator_concurrent']:.2f} ms (target <= {CPU_TARGET_MS} ms)")
    floor = figures["grpc_relay_floor_cpu_ms_per_tick"]
    print(f"(4) floor of a grpc.aio relay, {args.trials} streams: {floor:.2f} ms CPU per tick (two echoes); "
          f"the orchestrator spends {figures['cpu_ms_per_tick_orchestrator_concurrent'] / floor:.2f}x that")
    print("    each round, cost per tick (orchestrator / bare relay / orchestrator with the minimal "
          f"environment) and CPU ms per tick at {args.trials} trials (orchestrator / floor): " + ", ".join(
              f"{r['cost_per_tick_vs_direct']:.2f}x / {r['bare_relay_cost_per_tick_vs_direct']:.2f}x / "
              f"{r['minimal_environment_cost_per_tick_vs_direct']:.2f}x and "
              f"{r['orchestrator_cpu_ms_per_tick_concurrent']:.2f} / "
              f"{r['grpc_relay_floor_cpu_ms_per_tick']:.2f}"
              for r in figures["rounds"]))
    write_json(args.json, figures)
    return 0


if __name__ == "__main__":
    sys.exit(main())
