"""Replay buffers and the stored map format: bit-packing, goal-channel redraw, capacity wrap."""

from __future__ import annotations

import numpy as np
import pytest

from mtasp.learning.maps import goal_map, pack_map, packed_size, unpack_map
from mtasp.learning.replay import ReplayBuffer, transition_fields
from mtasp.tasks.base import ArraySpec, MapGrid, TaskSpec
from tests.learning.toy import toy_spec

# The driving tasks' documented geometry: uint8[3, 75, 75] over a 22 m arena.
DRIVING = TaskSpec(
    name="driving-like", observation=ArraySpec((6,), np.float32), goal=ArraySpec((2,), np.float32),
    action=ArraySpec((2,), np.float32, [0.0, -0.6], [1.0, 0.6]),
    occupancy_map=ArraySpec((3, 75, 75), np.uint8),
    map_grid=MapGrid((-11.0, -11.0), (11.0, 11.0), (75, 75), goal_radius=1.0), success_reward=5.0)


def test_bit_packing_round_trips_and_is_eight_times_smaller() -> None:
    rng = np.random.default_rng(0)
    maps = (rng.random((5, 2, 75, 75)) < 0.1).astype(np.uint8)
    packed = pack_map(maps)
    assert packed.dtype == np.uint8
    assert packed.shape == (5, packed_size(DRIVING))
    assert packed_size(DRIVING) <= 2 * 75 * 75 // 8 + 2
    np.testing.assert_array_equal(unpack_map(packed, (75, 75)), maps)


def test_goal_channel_is_redrawn_from_the_goal() -> None:
    rng = np.random.default_rng(1)
    maps = (rng.random((3, 2, 75, 75)) < 0.1).astype(np.uint8)
    goals = np.array([[0.0, 0.0], [5.0, -3.0], [-10.0, 10.0]], np.float32)
    full = goal_map(DRIVING, pack_map(maps), goals)
    assert full.shape == (3, 3, 75, 75)
    np.testing.assert_array_equal(full[:, :2], maps)
    np.testing.assert_array_equal(full[:, 2], DRIVING.map_grid.disk(goals))
    assert goal_map(DRIVING, pack_map(maps), None).shape == (3, 2, 75, 75)  # teachers: no goal


def test_a_million_driving_transitions_fit_in_a_few_gigabytes() -> None:
    buffer = ReplayBuffer(transition_fields(DRIVING, with_goal=True), 10, np.random.default_rng(0))
    assert buffer.nbytes_per_transition() * 1_000_000 < 3.0e9


def _transitions(start: int, count: int) -> dict[str, np.ndarray]:
    spec = toy_spec()
    fields = transition_fields(spec, with_goal=True)
    ids = np.arange(start, start + count)
    data = {name: np.zeros((count, *shape), dtype) for name, (shape, dtype) in fields.items()}
    data["reward"] = ids.astype(np.float32)
    return data


def test_capacity_wrap_keeps_the_newest_transitions_in_order() -> None:
    fields = transition_fields(toy_spec(), with_goal=True)
    buffer = ReplayBuffer(fields, capacity=5, rng=np.random.default_rng(0))
    buffer.add(_transitions(0, 3))
    assert len(buffer) == 3
    buffer.add(_transitions(3, 4))  # wraps
    assert len(buffer) == 5
    assert buffer.added == 7
    assert buffer.contents()["reward"].tolist() == [2, 3, 4, 5, 6]
    buffer.add(_transitions(7, 12))  # a batch larger than the buffer
    assert buffer.contents()["reward"].tolist() == [14, 15, 16, 17, 18]


def test_sampling_is_uniform_seeded_and_only_from_stored_rows() -> None:
    fields = transition_fields(toy_spec(), with_goal=True)
    draws = []
    for _ in range(2):
        buffer = ReplayBuffer(fields, capacity=10, rng=np.random.default_rng(3))
        buffer.add(_transitions(0, 4))
        draws.append(buffer.sample(4000)["reward"])
    np.testing.assert_array_equal(draws[0], draws[1])
    counts = np.bincount(draws[0].astype(int), minlength=4)
    assert set(np.unique(draws[0])) == {0, 1, 2, 3}
    assert counts.min() > 850  # 1000 expected each


def test_buffer_rejects_missing_fields_and_empty_sampling() -> None:
    buffer = ReplayBuffer(transition_fields(toy_spec(), True), 4, np.random.default_rng(0))
    with pytest.raises(ValueError, match="empty"):
        buffer.sample(1)
    data = _transitions(0, 2)
    del data["goal"]
    with pytest.raises(KeyError):
        buffer.add(data)


def test_between_and_restore_rebuild_a_buffer_before_and_after_a_capacity_wrap() -> None:
    fields = transition_fields(toy_spec(), with_goal=True)

    def fresh(seed: int = 5) -> ReplayBuffer:
        return ReplayBuffer(fields, capacity=5, rng=np.random.default_rng(seed))

    buffer = fresh()
    buffer.add(_transitions(0, 3))
    assert buffer.between(0, 3)["reward"].tolist() == [0, 1, 2]
    assert buffer.position == 3
    buffer.add(_transitions(3, 4))  # wraps: slots hold 5 6 2 3 4, the next write goes to slot 2
    assert buffer.between(2, 7)["reward"].tolist() == [2, 3, 4, 5, 6]  # oldest first
    assert buffer.slots(2, 7).tolist() == [2, 3, 4, 0, 1]
    assert buffer.position == 2
    with pytest.raises(ValueError, match=r"\[1, 7\) are not all stored: the buffer holds \[2, 7\)"):
        buffer.between(1, 7)
    arrays = buffer.between(2, 7)
    ring = {key: np.empty_like(values) for key, values in arrays.items()}
    for key, values in arrays.items():
        ring[key][buffer.slots(2, 7)] = values
    copy = fresh(seed=99)
    copy.rng.bit_generator.state = buffer.rng.bit_generator.state
    copy.restore(ring, buffer.position, buffer.added, capacity=buffer.capacity)
    assert len(copy) == 5
    assert copy.added == 7
    np.testing.assert_array_equal(copy.contents()["reward"], buffer.contents()["reward"])
    np.testing.assert_array_equal(copy.sample(50)["reward"], buffer.sample(50)["reward"])  # bit-exact
    buffer.add(_transitions(7, 1))
    copy.add(_transitions(7, 1))  # overwrites the same (oldest) slot
    assert copy.contents()["reward"].tolist() == buffer.contents()["reward"].tolist() == [3, 4, 5, 6, 7]

    small = fresh()  # the newest two only, oldest first
    small.restore(buffer.between(6, 8), 2, buffer.added)
    assert small.contents()["reward"].tolist() == [6, 7]
    assert small.added == 8
    small.add(_transitions(8, 1))
    assert small.contents()["reward"].tolist() == [6, 7, 8]
    assert small.between(7, 9)["reward"].tolist() == [7, 8]


def test_restore_rejects_other_fields_or_capacity() -> None:
    fields = transition_fields(toy_spec(), with_goal=True)
    buffer = ReplayBuffer(fields, capacity=5, rng=np.random.default_rng(0))
    buffer.add(_transitions(0, 3))
    arrays, position = buffer.between(0, 3), buffer.position
    with pytest.raises(ValueError, match="capacity 6"):
        ReplayBuffer(fields, 5, np.random.default_rng(0)).restore(arrays, position, 3, capacity=6)
    target = ReplayBuffer(fields, 5, np.random.default_rng(0))
    with pytest.raises(ValueError, match="do not fit"):
        target.restore({k: v for k, v in arrays.items() if k != "goal"}, position, 3)
    assert len(target) == 0
    assert target.added == 0
    with pytest.raises(ValueError, match="capacity 2"):
        ReplayBuffer(fields, 2, np.random.default_rng(0)).restore(arrays, position, 3)
