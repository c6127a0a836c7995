"""Trial samples as the datastore keeps them: a datalog sample converted, and a sample filtered.

:func:`stored_sample` follows the official datalog server (``datalogServer.go``,
``trialSampleFromDatalogSample``): one actor sample per actor, payloads (observations,
actions, reward user data, message payloads) gathered in ``payloads`` and referenced by index,
rewards spread over their receivers (``*``, ``class.*``, ``class.name`` or a name) and
aggregated as the confidence-weighted mean; an unknown sender or receiver is the environment
(-1). :func:`filter_sample` follows ``trialSampleFilter.go``.
"""

from __future__ import annotations

from collections.abc import Callable, MutableSequence, Sequence
from typing import Any

from cogment.api import common_pb2, datalog_pb2, trial_datastore_pb2

Field = trial_datastore_pb2.StoredTrialSampleField
ENVIRONMENT = -1


def _rewarded(receiver: str, indices: dict[str, int], actors: Sequence[common_pb2.ActorParams]) -> list[int]:
    if receiver in ("*", "*.*"):
        return list(indices.values())
    if "." in receiver:
        actor_class, _, name = receiver.partition(".")
        return [
            index
            for index, actor in enumerate(actors)
            if actor.actor_class == actor_class and name in ("*", actor.name)
        ]
    return [indices[receiver]] if receiver in indices else []


def stored_sample(
    trial_id: str, sample: datalog_pb2.DatalogSample, params: common_pb2.TrialParams
) -> trial_datastore_pb2.StoredTrialSample:
    indices = {actor.name: index for index, actor in enumerate(params.actors)}
    stored = trial_datastore_pb2.StoredTrialSample(
        trial_id=trial_id,
        tick_id=sample.info.tick_id,
        timestamp=sample.info.timestamp,
        state=sample.info.state,
    )
    actor_samples = [stored.actor_samples.add(actor=index) for index in range(len(indices))]
    payloads = stored.payloads

    def payload(data: bytes) -> int:
        payloads.append(data)
        return len(payloads) - 1

    if sample.HasField("observations"):
        observation_index = [payload(data) for data in sample.observations.observations]
        for actor, observation in enumerate(sample.observations.actors_map):
            actor_samples[actor].observation = observation_index[observation]
    for actor, action in enumerate(sample.actions):
        actor_samples[actor].action = payload(action.content)
    _add_rewards(sample, params, indices, actor_samples, payload)
    for message in sample.messages:
        index = payload(message.payload.value)
        receiver = indices.get(message.receiver_name, ENVIRONMENT)
        sender = indices.get(message.sender_name, ENVIRONMENT)
        if receiver >= 0:
            actor_samples[receiver].received_messages.add(sender=sender, payload=index)
        if sender >= 0:
            actor_samples[sender].sent_messages.add(receiver=receiver, payload=index)
    return stored


def _add_rewards(sample: datalog_pb2.DatalogSample, params: common_pb2.TrialParams, indices: dict[str, int],
                 actor_samples: list[Any], payload: Callable[[bytes], int]) -> None:
    sources_of: dict[int, list[common_pb2.RewardSource]] = {}
    for reward in sample.rewards:
        for actor in _rewarded(reward.receiver_name, indices, params.actors):
            sources_of.setdefault(actor, [])
            for source in reward.sources:
                sources_of[actor].append(source)
                data = payload(source.user_data.value) if source.user_data.value else None
                sender = indices.get(source.sender_name, ENVIRONMENT)
                received = actor_samples[actor].received_rewards.add(
                    sender=sender, reward=source.value, confidence=source.confidence
                )
                if data is not None:
                    received.user_data = data
                if sender >= 0:
                    sent = actor_samples[sender].sent_rewards.add(
                        receiver=actor, reward=source.value, confidence=source.confidence
                    )
                    if data is not None:
                        sent.user_data = data
    for actor, sources in sources_of.items():
        weighted = [
            (source.value * source.confidence, source.confidence)
            for source in sources
            if source.confidence > 0
        ]
        total = sum(confidence for _, confidence in weighted)
        actor_samples[actor].reward = sum(value for value, _ in weighted) / total if total > 0 else 0.0


def _selected_actors(
    request: trial_datastore_pb2.RetrieveSamplesRequest, params: common_pb2.TrialParams
) -> set[int]:
    names, classes, implementations = (
        set(request.actor_names),
        set(request.actor_classes),
        set(request.actor_implementations),
    )
    return {
        index
        for index, actor in enumerate(params.actors)
        if (not names or actor.name in names)
        and (not classes or actor.actor_class in classes)
        and (not implementations or actor.implementation in implementations)
    }


def filter_sample(
    sample: trial_datastore_pb2.StoredTrialSample,
    params: common_pb2.TrialParams,
    request: trial_datastore_pb2.RetrieveSamplesRequest,
) -> trial_datastore_pb2.StoredTrialSample:
    """The requested actors and fields of ``sample``; unselected payloads are left empty."""
    actors = _selected_actors(request, params)
    every_field = set(Field.values()) - {Field.STORED_TRIAL_SAMPLE_FIELD_UNKNOWN}
    wanted = (
        set(request.selected_sample_fields) & every_field if request.selected_sample_fields else every_field
    )
    if len(actors) == len(params.actors) and wanted == every_field:
        return sample
    filtered = trial_datastore_pb2.StoredTrialSample(
        user_id=sample.user_id,
        trial_id=sample.trial_id,
        tick_id=sample.tick_id,
        timestamp=sample.timestamp,
        state=sample.state,
        payloads=[b""] * len(sample.payloads),
    )
    for actor_sample in sample.actor_samples:
        if actor_sample.actor in actors:
            _copy_fields(
                actor_sample,
                filtered.actor_samples.add(actor=actor_sample.actor),
                wanted,
                sample.payloads,
                filtered.payloads,
            )
    return filtered


def _copy_fields(source: trial_datastore_pb2.StoredTrialActorSample,
                 target: trial_datastore_pb2.StoredTrialActorSample, wanted: set[int],
                 payloads: Sequence[bytes], kept: MutableSequence[bytes]) -> None:
    """The ``wanted`` fields of ``source`` into ``target``, and the payloads they use into ``kept``."""
    def keep(index: int) -> None:
        kept[index] = payloads[index]

    if source.HasField("observation") and Field.STORED_TRIAL_SAMPLE_FIELD_OBSERVATION in wanted:
        target.observation = source.observation
        keep(source.observation)
    if source.HasField("action") and Field.STORED_TRIAL_SAMPLE_FIELD_ACTION in wanted:
        target.action = source.action
        keep(source.action)
    if source.HasField("reward") and Field.STORED_TRIAL_SAMPLE_FIELD_REWARD in wanted:
        target.reward = source.reward
    _copy_rewards(source, target, wanted, keep)
    _copy_messages(source, target, wanted, keep)


def _copy_rewards(source: trial_datastore_pb2.StoredTrialActorSample,
                  target: trial_datastore_pb2.StoredTrialActorSample, wanted: set[int],
                  keep: Callable[[int], None]) -> None:
    for field, values, into in (
        (Field.STORED_TRIAL_SAMPLE_FIELD_RECEIVED_REWARDS, source.received_rewards, target.received_rewards),
        (Field.STORED_TRIAL_SAMPLE_FIELD_SENT_REWARDS, source.sent_rewards, target.sent_rewards),
    ):
        if field not in wanted:
            continue
        for reward in values:
            into.add().CopyFrom(reward)
            if reward.HasField("user_data"):
                keep(reward.user_data)


def _copy_messages(source: trial_datastore_pb2.StoredTrialActorSample,
                   target: trial_datastore_pb2.StoredTrialActorSample, wanted: set[int],
                   keep: Callable[[int], None]) -> None:
    for field, values, into in (
        (Field.STORED_TRIAL_SAMPLE_FIELD_RECEIVED_MESSAGES, source.received_messages,
         target.received_messages),
        (Field.STORED_TRIAL_SAMPLE_FIELD_SENT_MESSAGES, source.sent_messages, target.sent_messages),
    ):
        if field not in wanted:
            continue
        for message in values:
            into.add().CopyFrom(message)
            keep(message.payload)
