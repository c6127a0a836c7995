"""Uniform replay: a fixed-capacity ring of named, typed arrays.

One :class:`ReplayBuffer` per agent (each teacher, the student, the intern), plus one for
the student's demonstrations, kept apart so the BC loss only ever sees the teachers'
actions. Fields are declared up front (:func:`transition_fields`), so memory is allocated
once; maps are stored bit-packed (``mtasp.learning.maps``). Sampling is uniform with
replacement, from a seeded generator.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from mtasp.learning.maps import packed_size, pooled_field, pooled_packed_size
from mtasp.tasks.base import TaskSpec

Transitions = dict[str, np.ndarray]
"""A batch of transitions: field name -> array with the batch on axis 0."""


MAP_FIELDS = ("map", "next_map")  # a transition's full maps (packed channels 0-1) as built from a phase


def transition_fields(spec: TaskSpec, with_goal: bool,
                      block: int = 1) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """The stored fields of one agent's transitions, with their shapes and dtypes.

    ``vector``/``next_vector`` are the task's state vectors, ``goal`` the (possibly
    relabelled) desired goal of goal-conditioned agents, ``map``/``next_map`` the packed
    car/obstacle channels, ``action`` the action normalised to [-1, 1], ``teacher`` the index
    of the teacher whose goal it was (-1: none), used by the authors' BC form. With a map
    pooling ``block`` > 1, ``pooled_map``/``next_pooled_map`` hold the pooled maps in their
    place: they are all the encoder reads, and the full maps were 2.8 of a driving
    transition's 2.9 KB (11 GB of buffers for a 300-episode cell).
    """
    obs, act = spec.observation.shape, spec.action.shape
    fields: dict[str, tuple[tuple[int, ...], np.dtype]] = {
        "vector": (obs, np.dtype(np.float32)),
        "next_vector": (obs, np.dtype(np.float32)),
        "action": (act, np.dtype(np.float32)),
        "reward": ((), np.dtype(np.float32)),
        "terminated": ((), np.dtype(bool)),
        "truncated": ((), np.dtype(bool)),
        "teacher": ((), np.dtype(np.int16)),
    }
    if with_goal:
        fields["goal"] = (spec.goal.shape, np.dtype(np.float32))
    if spec.occupancy_map is not None:
        for key in MAP_FIELDS:
            if block > 1:
                fields[pooled_field(key)] = ((pooled_packed_size(spec, block),), np.dtype(np.uint8))
            else:
                fields[key] = ((packed_size(spec),), np.dtype(np.uint8))
    return fields


def ring_slots(position: int, added: int, capacity: int, start: int, end: int) -> np.ndarray:
    """The slots of the ``start``-th to ``end``-th added transitions in a ring of ``capacity`` whose
    next write goes to ``position`` after ``added`` transitions (the newest sit just before it)."""
    return (position - added + np.arange(start, end)) % capacity


class ReplayBuffer:
    """A ring buffer of transitions; once full, new transitions overwrite the oldest."""

    def __init__(self, fields: Mapping[str, tuple[tuple[int, ...], np.dtype]], capacity: int,
                 rng: np.random.Generator) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        # np.zeros maps pages lazily: an unfilled 1e6-transition buffer costs no memory.
        self._data = {name: np.zeros((capacity, *shape), dtype) for name, (shape, dtype) in fields.items()}
        self._rng = rng
        self._next = 0      # where the next transition goes
        self._size = 0
        self.added = 0      # transitions ever added (the size stops at capacity)

    def __len__(self) -> int:
        return self._size

    @property
    def position(self) -> int:
        """The slot the next transition goes to."""
        return self._next

    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(self._data)

    def add(self, transitions: Mapping[str, np.ndarray]) -> None:
        """Append a batch (every field, same length); wraps around at capacity."""
        if set(transitions) != set(self._data):
            raise KeyError(f"transition fields {sorted(transitions)} != buffer fields {sorted(self._data)}")
        count = len(next(iter(transitions.values())))
        if count == 0:
            return
        if count > self.capacity:  # only the newest `capacity` survive anyway
            transitions = {k: v[-self.capacity:] for k, v in transitions.items()}
            count = self.capacity
        for name, values in transitions.items():
            if len(values) != count:
                raise ValueError(f"field '{name}' has {len(values)} rows, expected {count}")
        # Two slice copies (before and after the wrap), not a scatter through an index array:
        # a scatter into pages not yet touched costs ~8x a slice copy (55 ms against 7 ms for
        # 2,000 driving transitions), and a buffer's pages are all new until it fills.
        first = min(count, self.capacity - self._next)
        for name, values in transitions.items():
            self._data[name][self._next:self._next + first] = values[:first]
            self._data[name][:count - first] = values[first:]
        self._next = int((self._next + count) % self.capacity)
        self._size = min(self._size + count, self.capacity)
        self.added += count

    def sample(self, batch_size: int) -> Transitions:
        """``batch_size`` transitions drawn uniformly, with replacement."""
        if self._size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        index = self._rng.integers(0, self._size, size=batch_size)
        return {name: values[index] for name, values in self._data.items()}

    def contents(self) -> Transitions:
        """Every stored transition, oldest first (for tests and inspection)."""
        order = (self._next - self._size + np.arange(self._size)) % self.capacity
        return {name: values[order] for name, values in self._data.items()}

    @property
    def rng(self) -> np.random.Generator:
        """The generator :meth:`sample` draws from (its ``bit_generator.state`` is what to save)."""
        return self._rng

    def between(self, start: int, end: int) -> Transitions:
        """The transitions added ``start``-th to ``end``-th (``[start, end)`` of :attr:`added`), oldest first.

        Only stored transitions can be asked for: ``added - len(self) <= start <= end <= added``.
        """
        if not self.added - self._size <= start <= end <= self.added:
            raise ValueError(f"transitions [{start}, {end}) are not all stored: the buffer holds "
                             f"[{self.added - self._size}, {self.added})")
        slots = self.slots(start, end)
        return {name: values[slots] for name, values in self._data.items()}

    def slots(self, start: int, end: int) -> np.ndarray:
        """The ring slots of the transitions added ``start``-th to ``end``-th (the newest: just before
        :attr:`position`)."""
        return ring_slots(self._next, self.added, self.capacity, start, end)

    def restore(self, arrays: Mapping[str, np.ndarray], position: int, added: int,
                capacity: int | None = None) -> None:
        """Refill slots ``0..len(arrays)-1`` with ``arrays``; the next write goes to ``position``.

        ``added`` is the new count of transitions ever added.

        The filled slots of a buffer are always its first ``len(self)``, so the arrays of
        :meth:`between` put back in :meth:`slots` order rebuild a buffer exactly: the same
        slots, and so the same samples for the same generator state.

        ``capacity``, when given, is that of the buffer the state came from: it must equal
        this one's, as must the fields. A :class:`ValueError` says what does not fit; the
        buffer is changed only once everything fits.
        """
        if set(arrays) != set(self._data) or (capacity is not None and capacity != self.capacity):
            raise ValueError(f"replay fields {sorted(arrays)} (capacity {capacity}) do not fit this "
                             f"run's buffer ({sorted(self._data)}, capacity {self.capacity})")
        sizes = {len(values) for values in arrays.values()}
        if len(sizes) > 1:
            raise ValueError(f"replay fields have different lengths: {sorted(sizes)}")
        size = sizes.pop() if sizes else 0
        if size > self.capacity:
            raise ValueError(f"{size} transitions do not fit a replay buffer of capacity {self.capacity}")
        for name, values in arrays.items():
            self._data[name][:size] = values
        self._size = size
        self._next = int(position) % self.capacity
        self.added = int(added)

    def nbytes_per_transition(self) -> int:
        return sum(v[0].nbytes for v in self._data.values())
