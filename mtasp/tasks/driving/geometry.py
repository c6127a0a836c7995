"""2-D oriented boxes: the one primitive of the driving world.

Walls, track segments, obstacles and the car's footprint are all oriented rectangles, stored as
``float64[N, 5]`` rows ``(cx, cy, half_x, half_y, yaw)``. The same rows build the PyBullet
bodies, rasterise the occupancy map and decide goal validity and spawn clearance, so the map
and the physics cannot disagree.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from mtasp.tasks.base import MapGrid

BOX_FIELDS = 5


def as_boxes(boxes: np.ndarray) -> np.ndarray:
    """Any box or boxes as ``float64[N, 5]``."""
    return np.asarray(boxes, dtype=np.float64).reshape(-1, BOX_FIELDS)


def _local(points: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points ``[..., 2]`` in each box's frame: two arrays ``[..., N]``."""
    dx = points[..., 0, None] - boxes[:, 0]
    dy = points[..., 1, None] - boxes[:, 1]
    cos, sin = np.cos(boxes[:, 4]), np.sin(boxes[:, 4])
    return cos * dx + sin * dy, -sin * dx + cos * dy


def points_in_boxes(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """``bool[..., N]``: whether each point lies inside (or on the edge of) each box."""
    boxes = as_boxes(boxes)
    u, v = _local(np.asarray(points, dtype=np.float64), boxes)
    return (np.abs(u) <= boxes[:, 2]) & (np.abs(v) <= boxes[:, 3])


def distance_to_boxes(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """``float64[..., N]``: Euclidean distance from each point to each box (0 inside)."""
    boxes = as_boxes(boxes)
    u, v = _local(np.asarray(points, dtype=np.float64), boxes)
    du = np.maximum(np.abs(u) - boxes[:, 2], 0.0)
    dv = np.maximum(np.abs(v) - boxes[:, 3], 0.0)
    return np.hypot(du, dv)


def _axes(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cos, sin = np.cos(boxes[:, 4]), np.sin(boxes[:, 4])
    return np.stack([cos, sin], -1), np.stack([-sin, cos], -1)


def boxes_overlap(box: np.ndarray, boxes: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """``bool[N]``: whether ``box`` (one row), grown by ``margin`` on every side, overlaps each box.

    Separating-axis test on the four edge normals; touching counts as overlapping.
    """
    boxes = as_boxes(boxes)
    a = as_boxes(box)[0].copy()
    a[2:4] += margin
    a_u, a_v = _axes(a[None])      # [1, 2] each, broadcast against the boxes' [N, 2]
    b_u, b_v = _axes(boxes)
    delta = boxes[:, :2] - a[:2]

    def reach(axis: np.ndarray, u: np.ndarray, v: np.ndarray, hx: object, hy: object) -> np.ndarray:
        return hx * np.abs((axis * u).sum(-1)) + hy * np.abs((axis * v).sum(-1))

    separated = np.zeros(len(boxes), dtype=bool)
    for axis in (a_u, a_v, b_u, b_v):
        gap = np.abs((delta * axis).sum(-1))
        separated |= gap > reach(axis, a_u, a_v, a[2], a[3]) + reach(axis, b_u, b_v, boxes[:, 2], boxes[:, 3])
    return ~separated


def rasterize_boxes(grid: MapGrid, boxes: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """Mark every cell of ``grid`` whose square overlaps a box (conservative rasterisation).

    Conservative so that thin walls and small bodies never vanish from the map, and the car
    always occupies at least one cell.
    """
    out = np.zeros(grid.size, dtype=np.uint8) if out is None else out
    for cx, cy, hx, hy, yaw in as_boxes(boxes).tolist():
        rasterize_box(grid, out, cx, cy, hx, hy, yaw)
    return out


@functools.cache
def _cell_steps(grid: MapGrid) -> tuple[np.ndarray, np.ndarray]:
    """``k * cell width`` for every column k and ``k * cell height`` for every row: the same
    products ``np.arange(k0, k1) * cell`` gives, computed once per grid."""
    rows, cols = grid.size
    return (np.arange(cols) * ((grid.high[0] - grid.low[0]) / cols),
            np.arange(rows) * ((grid.high[1] - grid.low[1]) / rows))


def rasterize_box(grid: MapGrid, out: np.ndarray, cx: float, cy: float, hx: float, hy: float,
                  yaw: float) -> None:
    """:func:`rasterize_boxes` of one box given as plain floats, into ``out``.

    The box is tested only over its bounding window, in plain floats and ``math`` where it
    can be: drawing the car is done every step, so this is a few microseconds of numpy.
    """
    rows, cols = grid.size
    cell_w = (grid.high[0] - grid.low[0]) / cols
    cell_h = (grid.high[1] - grid.low[1]) / rows
    half_w, half_h = cell_w / 2, cell_h / 2
    c, s = math.cos(yaw), math.sin(yaw)
    ac, as_ = abs(c), abs(s)
    ex, ey = hx * ac + hy * as_, hx * as_ + hy * ac  # half extents of the bounding box
    c0 = max(math.floor((cx - ex - grid.low[0]) / cell_w), 0)
    c1 = min(math.floor((cx + ex - grid.low[0]) / cell_w) + 1, cols)
    r0 = max(math.floor((grid.high[1] - (cy + ey)) / cell_h), 0)
    r1 = min(math.floor((grid.high[1] - (cy - ey)) / cell_h) + 1, rows)
    if c0 >= c1 or r0 >= r1:
        return
    col_steps, row_steps = _cell_steps(grid)
    dx = (grid.low[0] - cx + half_w) + col_steps[None, c0:c1]
    dy = (grid.high[1] - cy - half_h) - row_steps[r0:r1, None]
    hit = ((np.abs(dx) < half_w + ex) & (np.abs(dy) < half_h + ey)
           & (np.abs(c * dx + s * dy) < hx + half_w * ac + half_h * as_)
           & (np.abs(c * dy - s * dx) < hy + half_w * as_ + half_h * ac))
    out[r0:r1, c0:c1] |= hit
