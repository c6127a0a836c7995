"""Who receives a reward or a message, and what value an aggregated reward carries."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Protocol

from cogment.api import common_pb2


class Named(Protocol):
    name: str
    actor_class: str


def resolve_receivers(pattern: str, actors: Sequence[Named],
                      index_by_name: dict[str, int]) -> list[int]:
    """Indexes of the actors that ``pattern`` names; empty when it names none.

    ``name`` first (an actor may have a dot in its name), then ``*`` (every actor, never the
    environment), then ``class.*`` and ``class.name``.
    """
    index = index_by_name.get(pattern)
    if index is not None:
        return [index]
    if pattern == "*":
        return list(range(len(actors)))
    actor_class, dot, name = pattern.partition(".")
    if not dot:
        return []
    if name == "*":
        return [i for i, actor in enumerate(actors) if actor.actor_class == actor_class]
    index = index_by_name.get(name)
    if index is not None and actors[index].actor_class == actor_class:
        return [index]
    return []


def aggregate_value(sources: Iterable[common_pb2.RewardSource]) -> float:
    """The confidence-weighted mean of the sources with a positive confidence, else 0."""
    value_sum = 0.0
    confidence_sum = 0.0
    for source in sources:
        if source.confidence > 0.0:
            value_sum += source.value * source.confidence
            confidence_sum += source.confidence
    return value_sum / confidence_sum if confidence_sum > 0.0 else 0.0
