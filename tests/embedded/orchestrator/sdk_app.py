"""Real ``cogment`` SDK components that the orchestrator tests run as a subprocess.

One process serves, on one port: a scripted environment, scripted actors of every class, a
datalog and a pre-trial hook. Each records what it sees, one JSON object a line, in
``RECORD_DIR/<trial id>/<name>.jsonl`` ("done" is the last record), so the tests can check
the orchestrator's behaviour from the SDK side. Scripts come in the configs' JSON
(``task_options_json``): see ``EnvScript`` and ``ActorScript`` below.

Usage: sdk_app.py PORT RECORD_DIR [--only actors]
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import sys
from pathlib import Path

import cogment

from mtasp.spec import cog_settings, pb

OVERSIZED_BYTES = 5 * 1024 * 1024  # over the orchestrator's 4 MiB message limit
# any bytes field of the observation will do to make it oversized (the spec is the project's)
_BYTES_FIELD = next(f.name for f in pb.Observation.DESCRIPTOR.fields if f.type == f.TYPE_BYTES)


class Recorder:
    def __init__(self, root: Path, trial_id: str, name: str) -> None:
        folder = root / trial_id
        folder.mkdir(parents=True, exist_ok=True)
        self._file = (folder / f"{name}.jsonl").open("a")

    def __call__(self, **record) -> None:
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def _script(config) -> dict:
    return json.loads(config.task_options_json) if config is not None and config.task_options_json else {}


def _rewards(event) -> list:
    return [[r.tick_id, round(r.value, 6), [[s.sender_name, s.value, s.confidence] for s in r.all_sources()]]
            for r in event.rewards]


def _messages(event) -> list:
    out = []
    for m in event.messages:
        payload = pb.Action()
        m.payload.Unpack(payload)
        out.append([m.tick_id, m.sender_name, m.receiver_name, payload.values.decode()])
    return out


def _send_scripted(session, script: dict, tick: int, who: str) -> None:
    for reward in script.get("rewards", []):
        if reward["at"] == tick:
            session.add_reward(value=reward["value"], confidence=reward.get("confidence", 1.0),
                               to=reward["to"], tick_id=reward.get("tick_id", -1))
    for message in script.get("messages", []):
        if message["at"] == tick:
            session.send_message(pb.Action(values=f"{who}@{tick}".encode()), to=message["to"])


def make_environment(root: Path):
    async def environment(session):
        """EnvScript: end_at (env-initiated end at that tick), oversize_at, rewards, messages."""
        script = _script(session.config)
        record = Recorder(root, session.get_trial_id(), session.name)
        actors = [[a.actor_name, a.actor_class_name] for a in session.get_active_actors()]
        record(ev="init", impl=session.impl_name, actors=actors,
               config=session.config.task if session.config else None)
        tick = 0
        session.start([("*", pb.Observation(step=tick))])
        async for event in session.all_events():
            actions = [[a.status.name, a.tick_id, a.action.values.decode() if a.action else None]
                       for a in event.actions]
            record(ev="event", type=event.type.name, tick=session.get_tick_id(), actions=actions,
                   messages=_messages(event))
            if not event.actions:
                continue
            tick += 1
            _send_scripted(session, script, tick - 1, session.name)
            obs = pb.Observation(step=tick)
            if script.get("oversize_at") == tick:
                setattr(obs, _BYTES_FIELD, b"\0" * OVERSIZED_BYTES)
            if event.type == cogment.EventType.ENDING or script.get("end_at") == tick:
                session.end([("*", obs)])
            else:
                session.produce_observations([("*", obs)])
        record(ev="done")
        record.close()
    return environment


def make_actor(root: Path):
    async def actor(session):
        """ActorScript: crash_on_init, exit_at (kills this process), skip [ticks], rewards, messages."""
        script = _script(session.config)
        if script.get("crash_on_init"):
            raise RuntimeError("this actor crashes during init, as scripted")
        record = Recorder(root, session.get_trial_id(), session.name)
        record(ev="init", impl=session.impl_name, actor_class=session.class_name, env_name=session.env_name,
               model_id=session.config.model_id if session.config else None)
        session.start()
        async for event in session.all_events():
            obs = event.observation
            record(ev="event", type=event.type.name, tick=obs.tick_id if obs else None,
                   step=obs.observation.step if obs else None, rewards=_rewards(event),
                   messages=_messages(event))
            if obs is None or event.type != cogment.EventType.ACTIVE:
                continue
            if script.get("exit_at") == obs.tick_id:
                os._exit(3)  # a crash, as the orchestrator sees it
            _send_scripted(session, script, obs.tick_id, session.name)
            if obs.tick_id not in script.get("skip", []):
                session.do_action(pb.Action(values=f"{session.name}:{obs.tick_id}".encode()))
        record(ev="done")
        record.close()
    return actor


def make_datalog(root: Path):
    async def datalog(session):
        record = Recorder(root, session.trial_id, "datalog")
        params = session.trial_parameters
        record(ev="params", user_id=session.user_id, max_steps=params.max_steps,
               env_name=params.environment_name, actors=[a.name for a in params.actors],
               nb_buffered_ticks=params.nb_buffered_ticks)
        session.start()
        async for sample in session.all_samples():
            raw = sample._raw_sample
            record(ev="sample", has_info=raw.HasField("info"), tick=raw.info.tick_id,
                   state=raw.info.state, events=list(raw.info.special_events),
                   out_of_sync=raw.info.out_of_sync, has_obs=raw.HasField("observations"),
                   obs_tick=raw.observations.tick_id, nb_obs=len(raw.observations.observations),
                   actions=[[a.tick_id, pb.Action.FromString(a.content).values.decode()]
                            for a in raw.actions],
                   rewards=[[r.tick_id, r.receiver_name, [[s.sender_name, s.value, s.confidence]
                                                          for s in r.sources]] for r in raw.rewards],
                   messages=[[m.tick_id, m.sender_name, m.receiver_name] for m in raw.messages],
                   default=list(raw.default_actors), unavailable=list(raw.unavailable_actors))
            if raw.info.state == cogment.TrialState.ENDED.value:
                break
        record(ev="done")
        record.close()
    return datalog


async def pre_trial_hook(session):
    """Adds a property, caps max_steps at 3; fails when the trial config's run_id is 'fail'."""
    params = session.trial_parameters
    config = params.config
    if config is not None and config.run_id == "fail":
        raise RuntimeError("the hook refuses run_id 'fail'")
    properties = dict(params.properties)
    properties["hooked_by"] = session.get_user_id()
    properties["run_id"] = config.run_id if config is not None else ""
    params.properties = properties
    params.max_steps = 3


async def main(port: int, root: Path, only_actors: bool) -> None:
    context = cogment.Context(cog_settings=cog_settings, user_id="sdk-app", prometheus_registry=None)
    context.register_actor(make_actor(root), "scripted", ["teacher", "student", "intern"])
    if not only_actors:
        context.register_environment(make_environment(root), "scripted")
        context.register_datalog(make_datalog(root))
        context.register_pre_trial_hook(pre_trial_hook)
    await context.serve_all_registered(cogment.ServedEndpoint(port=port))


async def join(root: Path, trial_id: str, orchestrator: str, actor_name: str) -> None:
    """Join ``trial_id`` as the client actor ``actor_name`` (the scripted actor plays it)."""
    context = cogment.Context(cog_settings=cog_settings, user_id="sdk-client", prometheus_registry=None)
    context.register_actor(make_actor(root), "scripted", ["teacher", "student", "intern"])
    await context.join_trial(trial_id, cogment.Endpoint(orchestrator), actor_name=actor_name)


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    if sys.argv[1] == "--join":  # --join RECORDS TRIAL_ID ORCHESTRATOR ACTOR_NAME
        asyncio.run(join(Path(sys.argv[2]), sys.argv[3], sys.argv[4], sys.argv[5]))
    else:
        asyncio.run(main(int(sys.argv[1]), Path(sys.argv[2]), "--only-actors" in sys.argv))
