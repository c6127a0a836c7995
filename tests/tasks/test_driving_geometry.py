"""Driving geometry without a simulator: map codec, rasterisation, arenas, layouts, specs."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from mtasp.tasks import task_spec
from mtasp.tasks.base import MapGrid
from mtasp.tasks.driving import BlockArena, Layout, RacetrackArena
from mtasp.tasks.driving.car import CarParams, ackermann_angles, car_urdf
from mtasp.tasks.driving.geometry import boxes_overlap, distance_to_boxes, points_in_boxes, rasterize_boxes
from mtasp.tasks.occupancy import pack_map, packed_size, unpack_map

GRID = MapGrid(low=(-12.0, -12.0), high=(12.0, 12.0), size=(75, 75), goal_radius=1.0)


def cell_intervals(grid: MapGrid) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """x and y extents of every column and row (row 0 at the top), computed independently."""
    width = (grid.high[0] - grid.low[0]) / grid.size[1]
    height = (grid.high[1] - grid.low[1]) / grid.size[0]
    x0 = grid.low[0] + np.arange(grid.size[1]) * width
    y1 = grid.high[1] - np.arange(grid.size[0]) * height
    return x0, x0 + width, y1 - height, y1


def test_pack_map_round_trip_and_size() -> None:
    rng = np.random.default_rng(0)
    maps = rng.integers(0, 2, size=(4, 2, 3, 75, 75), dtype=np.uint8)
    packed = pack_map(maps)
    assert packed.shape == (4, 2, packed_size(3, (75, 75)))
    assert packed.dtype == np.uint8
    assert packed_size(3, (75, 75)) == 3 * 704  # about 2.1 KB on the wire
    np.testing.assert_array_equal(unpack_map(packed, 3, (75, 75)), maps)
    # Channels are packed separately, so the first two channels' bytes are a prefix.
    np.testing.assert_array_equal(pack_map(maps[:, :, :2]), packed[..., : 2 * 704])


def test_pack_map_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="binary"):
        pack_map(np.full((3, 4, 4), 2, dtype=np.uint8))
    with pytest.raises(ValueError, match="channels, rows, cols"):
        pack_map(np.zeros((4, 4), dtype=np.uint8))
    with pytest.raises(ValueError, match="expected 6"):
        unpack_map(np.zeros(5, dtype=np.uint8), 3, (4, 4))


def test_rasterize_axis_aligned_box_marks_exactly_the_overlapped_cells() -> None:
    box = np.array([1.37, -2.05, 1.6, 0.7, 0.0])
    x0, x1, y0, y1 = cell_intervals(GRID)
    cols = (x1 > box[0] - box[2]) & (x0 < box[0] + box[2])
    rows = (y1 > box[1] - box[3]) & (y0 < box[1] + box[3])
    np.testing.assert_array_equal(rasterize_boxes(GRID, box), np.outer(rows, cols).astype(np.uint8))
    # A quarter turn swaps the extents.
    turned = rasterize_boxes(GRID, [box[0], box[1], box[2], box[3], math.pi / 2])
    cols = (x1 > box[0] - box[3]) & (x0 < box[0] + box[3])
    rows = (y1 > box[1] - box[2]) & (y0 < box[1] + box[2])
    np.testing.assert_array_equal(turned, np.outer(rows, cols).astype(np.uint8))


def test_rasterize_rotated_boxes_is_conservative_and_tight() -> None:
    rng = np.random.default_rng(1)
    boxes = np.column_stack([rng.uniform(-10, 10, (20, 2)), rng.uniform(0.1, 2, (20, 2)),
                             rng.uniform(-math.pi, math.pi, 20)])
    marked = rasterize_boxes(GRID, boxes).astype(bool)
    x, y = GRID.cell_centres()
    centres = np.stack([x, y], axis=-1)
    assert np.all(marked[points_in_boxes(centres, boxes).any(-1)])  # every covered centre is marked
    half_diagonal = math.hypot(24 / 75, 24 / 75) / 2
    near = (distance_to_boxes(centres, boxes) <= half_diagonal).any(-1)
    assert not np.any(marked & ~near)  # nothing far from a box is marked
    # A box much smaller than a cell still shows up.
    assert rasterize_boxes(GRID, [0.01, 0.02, 0.05, 0.02, 0.3]).sum() >= 1


def test_boxes_overlap_separating_axes() -> None:
    unit = np.array([0.0, 0.0, 1.0, 1.0, 0.0])
    others = np.array([[2.5, 0, 1, 1, 0],             # apart along x
                       [2.0, 0, 1, 1, 0],             # touching
                       [2.3, 2.3, 1, 1, math.pi / 4],  # a diamond whose corner points at the square
                       [1.5, 1.5, 1, 1, math.pi / 4]])
    np.testing.assert_array_equal(boxes_overlap(unit, others), [False, True, False, True])
    np.testing.assert_array_equal(boxes_overlap(unit, others[:1], margin=0.6), [True])
    np.testing.assert_array_equal(boxes_overlap(unit, others[:1], margin=0.4), [False])


def test_block_arena_obstacles_are_all_random_and_inside() -> None:
    arena = BlockArena(n_obstacles=6, obstacle_size=(1.0, 3.0))
    rng = np.random.default_rng(2)
    first, second = arena.sample_obstacles(rng), arena.sample_obstacles(rng)
    assert first.shape == (6, 3)
    assert np.all(np.any(first != second, axis=1))  # every obstacle moved, none is fixed
    boxes = arena.obstacle_boxes(first)
    assert np.allclose(boxes[:, 2:4], [0.5, 1.5])
    corners = np.abs(boxes[:, :2]) + np.hypot(0.5, 1.5)
    assert np.all(corners <= arena.interior)


@pytest.mark.parametrize("arena", [BlockArena(), RacetrackArena()], ids=["block", "racetrack"])
def test_goal_validity_reasons(arena) -> None:
    a, b = (8.0, 0.0) if isinstance(arena, RacetrackArena) else (0.0, 0.0)
    obstacle = np.array([[a, b, 1.0, 1.0, 0.3]])   # on the racetrack's right straight / block centre
    assert "outside the arena" in arena.invalid_reason(np.array([11.5, 0.0]), obstacle)
    assert "outside the arena" in arena.invalid_reason(np.array([0.0, -11.01]), obstacle)
    assert arena.invalid_reason(np.array([a + 0.9, b + 0.4]), obstacle) == "inside obstacle 0"
    free = np.array([arena.sample_free_point(np.random.default_rng(s), obstacle) for s in range(50)])
    assert all(arena.invalid_reason(g, obstacle) == "" for g in free)
    assert np.all(arena.free(free, obstacle))
    assert not arena.free(np.array([a, b]), obstacle)


def test_free_goals_are_uniform_over_free_space() -> None:
    arena = BlockArena()
    obstacles = arena.obstacle_boxes(arena.sample_obstacles(np.random.default_rng(4)))
    rng = np.random.default_rng(5)
    goals = np.array([arena.sample_free_point(rng, obstacles) for _ in range(4000)])
    # Each quadrant gets a share of the goals proportional to its free area (within 3 sigma).
    cells = np.random.default_rng(6).uniform(-11, 11, size=(200_000, 2))
    free = arena.free(cells, obstacles)
    for sx in (-1, 1):
        for sy in (-1, 1):
            area = np.mean(free & (np.sign(cells[:, 0]) == sx) & (np.sign(cells[:, 1]) == sy)) / free.mean()
            share = np.mean((np.sign(goals[:, 0]) == sx) & (np.sign(goals[:, 1]) == sy))
            assert abs(share - area) < 3 * math.sqrt(area * (1 - area) / len(goals)) + 0.005


def test_racetrack_wall_is_an_invalid_goal() -> None:
    arena = RacetrackArena()
    wall_middle = arena.centre_half[1] + arena.half_width + arena.track_wall / 2
    assert "inside a wall" in arena.invalid_reason(np.array([0.0, wall_middle]), np.zeros((0, 5)))


def test_racetrack_regions_and_sealed_walls() -> None:
    arena = RacetrackArena()
    a, b = arena.centre_half
    assert arena.invalid_reason(np.array([0.0, b]), np.zeros((0, 5))) == ""          # on the centreline
    assert "off the track" in arena.invalid_reason(np.array([0.0, 0.0]), np.zeros((0, 5)))    # infield
    assert "off the track" in arena.invalid_reason(np.array([10.8, 10.8]), np.zeros((0, 5)))  # outfield
    # Points along both walls' middle curves all lie inside a wall box: no gap to drive through.
    for offset in (arena.half_width + arena.track_wall / 2, -arena.half_width - arena.track_wall / 2):
        t = np.linspace(0, 2 * math.pi, 4000, endpoint=False)
        radius = arena.corner_radius + offset
        sx, sy = a - arena.corner_radius, b - arena.corner_radius
        # A rounded rectangle traced through its normal: the corner centre plus radius * normal.
        normal = np.stack([np.cos(t), np.sin(t)], axis=-1)
        curve = np.sign(normal) * [sx, sy] + radius * normal
        assert points_in_boxes(curve, arena.static_boxes).any(-1).all()
    # The walls never cover the track's centreline.
    centre = np.sign(normal) * [sx, sy] + arena.corner_radius * normal
    assert not points_in_boxes(centre, arena.static_boxes).any()


def test_racetrack_heading_follows_the_track() -> None:
    arena = RacetrackArena()
    # Counter-clockwise: east along the bottom straight, north along the right one.
    assert math.isclose(arena.heading(np.array([0.0, -5.5])), 0.0, abs_tol=1e-9)
    assert math.isclose(arena.heading(np.array([8.0, 0.0])), math.pi / 2, abs_tol=1e-9)


def test_bad_arena_options() -> None:
    with pytest.raises(ValueError, match="n_obstacles"):
        BlockArena(n_obstacles=-1)
    with pytest.raises(ValueError, match="obstacle_size"):
        BlockArena(obstacle_size=(0.0, 1.0))
    with pytest.raises(ValueError, match="outer wall"):
        RacetrackArena(centre_half=(10.0, 5.0))
    with pytest.raises(ValueError, match="unknown driving task option"):
        task_spec("driving-block", obstacles=3)
    with pytest.raises(ValueError, match="unknown task 'driving-nowhere'"):
        task_spec("driving-nowhere")


def test_layout_bytes_round_trip_and_errors() -> None:
    layout = Layout(obstacles=np.random.default_rng(3).normal(size=(4, 3)), car=(1.0, -2.0, 0.5))
    data = layout.to_bytes()
    back = Layout.from_bytes(data)
    assert back.obstacles.tobytes() == layout.obstacles.tobytes()
    assert back.car == layout.car
    with pytest.raises(ValueError, match="needs"):
        Layout.from_bytes(data[:-1])
    with pytest.raises(ValueError, match="not a driving layout"):
        Layout.from_bytes(b"X" * len(data))


def test_spec_needs_no_simulator() -> None:
    code = ("import sys; from mtasp.tasks import task_spec; s = task_spec('driving-racetrack'); "
            "assert s.occupancy_map.shape == (3, 75, 75) and s.success_reward == 5.0; "
            "assert 'pybullet' not in sys.modules, 'spec imported pybullet'")
    subprocess.run([sys.executable, "-c", code], check=True)
    spec = task_spec("driving-block", success_radius=0.5)
    np.testing.assert_array_equal(spec.action.low, np.float32([0.0, -0.6]))
    np.testing.assert_array_equal(spec.action.high, np.float32([1.0, 0.6]))
    assert spec.map_grid.goal_radius == 0.5
    assert spec.map_grid.size == (75, 75)


def test_car_model() -> None:
    params = CarParams()
    assert "<robot" in car_urdf(params)
    left, right = ackermann_angles(0.6, params)
    assert left > 0.6 > right > 0.5
    assert left < params.steer_joint_limit
    assert ackermann_angles(-0.6, params) == (-right, -left)
    with pytest.raises(ValueError, match="inside the chassis"):
        car_urdf(CarParams(track=0.6))
