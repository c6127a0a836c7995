"""Top-down RGB rendering of a driving task, drawn from the geometry (for videos and figures)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from mtasp.tasks.base import MapGrid
from mtasp.tasks.driving.geometry import rasterize_boxes

if TYPE_CHECKING:
    from mtasp.tasks.driving.task import DrivingTask

FLOOR = (222, 222, 215)
OFF_TRACK = (150, 170, 140)
WALL = (70, 70, 80)
OBSTACLE = (150, 105, 60)
GOAL = (60, 180, 75)
CAR = (210, 40, 40)
CAR_FRONT = (250, 200, 40)


def render_top_down(task: DrivingTask, size: int = 300) -> np.ndarray:
    """``uint8[size, size, 3]``: floor, off-track ground, walls, obstacles, goal disk and the car
    (its front quarter highlighted to show the heading), in the occupancy map's world frame."""
    if not isinstance(size, int) or size < 16:
        raise ValueError(f"render size must be an integer >= 16, got {size!r}")
    world = task.map_grid
    grid = MapGrid(low=world.low, high=world.high, size=(size, size),
                   goal_radius=task.config.success_radius)
    image = np.empty((size, size, 3), dtype=np.uint8)
    image[:] = FLOOR
    x, y = grid.cell_centres()
    off = task.arena.off_region(np.stack([x, y], axis=-1))
    image[off] = OFF_TRACK
    image[rasterize_boxes(grid, task.arena.static_boxes).astype(bool)] = WALL
    image[rasterize_boxes(grid, task.obstacle_boxes()).astype(bool)] = OBSTACLE
    observation = task.observe()
    if observation.desired_goal is not None:
        image[grid.disk(observation.desired_goal).astype(bool)] = GOAL
    footprint = task.footprint()[0]
    image[rasterize_boxes(grid, footprint).astype(bool)] = CAR
    cx, cy, half_l, half_w, yaw = footprint
    front = [cx + 0.75 * half_l * np.cos(yaw), cy + 0.75 * half_l * np.sin(yaw), 0.25 * half_l, half_w, yaw]
    image[rasterize_boxes(grid, np.asarray(front)).astype(bool)] = CAR_FRONT
    return image
