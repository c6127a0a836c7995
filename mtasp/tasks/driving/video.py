"""Animated GIFs of a driver on a driving task: evaluation turns drawn from the geometry.

Each turn is an ordinary evaluation turn (:class:`~mtasp.trial.turn.TurnMachine`, the same
start state and goal a student is scored on). Frames are the top-down render
(:func:`~mtasp.tasks.driving.render.render_top_down`: walls, obstacles, the goal disk, the car)
plus, as coloured rings, the goals the run's teachers would set from that start state (each
teacher's deterministic policy driven for ``teacher_steps`` from s0), and a caption saying who
drives. GIFs are written with Pillow (``requirements.txt``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from mtasp.seeding import generator
from mtasp.tasks.base import StartState
from mtasp.tasks.driving.task import DrivingTask
from mtasp.trial.turn import TurnConfig, TurnMachine

if TYPE_CHECKING:
    from mtasp.learning.policy import Actor

TEACHER_COLOURS = [(40, 90, 220), (200, 60, 200), (0, 160, 170), (230, 130, 20), (120, 80, 40),
                   (90, 90, 90), (20, 120, 40), (160, 30, 90)]
CAPTION_HEIGHT = 32
TRAIL = (210, 40, 40)


@dataclass(frozen=True)
class Clip:
    """One recorded turn: its frames and whether the driver reached the goal."""

    frames: list[Image.Image]
    success: bool
    steps: int


def teacher_goals(task: DrivingTask, state: StartState, teachers: Sequence[Actor],
                  steps: int) -> list[np.ndarray]:
    """The goal each teacher policy sets from ``state`` (no exploration); the task is left at ``state``."""
    goals, rng = [], generator(0, "actions")  # no exploration noise: the generator is never drawn from
    for teacher in teachers:
        task.restore(state)
        observation = task.observe()
        for _ in range(steps):
            observation = task.step(teacher.act(observation, 0.0, rng))
        goals.append(task.achieved_goal().copy())
    task.restore(state)
    return goals


def _pixel(task: DrivingTask, point: np.ndarray, size: int) -> tuple[float, float]:
    grid = task.map_grid
    x = (point[0] - grid.low[0]) / (grid.high[0] - grid.low[0]) * size
    y = (grid.high[1] - point[1]) / (grid.high[1] - grid.low[1]) * size
    return float(x), float(y)


def draw_frame(task: DrivingTask, size: int, caption: str, goals: Sequence[np.ndarray],
               trail: Sequence[np.ndarray] = ()) -> Image.Image:
    """The current state, the car's trail, the teachers' goals as rings and a caption (two lines) above."""
    image = Image.new("RGB", (size, size + CAPTION_HEIGHT), (255, 255, 255))
    image.paste(Image.fromarray(task.render(size)), (0, CAPTION_HEIGHT))
    draw = ImageDraw.Draw(image)
    if len(trail) > 1:
        points = [_pixel(task, p, size) for p in trail]
        draw.line([(x, y + CAPTION_HEIGHT) for x, y in points], fill=TRAIL, width=1)
    grid = task.map_grid
    radius = task.config.success_radius / (grid.high[0] - grid.low[0]) * size
    for k, goal in enumerate(goals):
        x, y = _pixel(task, goal, size)
        y += CAPTION_HEIGHT
        draw.ellipse([x - radius, y - radius, x + radius, y + radius],
                     outline=TEACHER_COLOURS[k % len(TEACHER_COLOURS)], width=2)
    draw.multiline_text((4, 2), caption, fill=(0, 0, 0), font=ImageFont.load_default(size=12), spacing=2)
    return image


def record_turn(task: DrivingTask, driver: Actor, seed: int, steps: int, label: str, *,
                teachers: Sequence[Actor] = (),
                teacher_steps: int = 0, size: int = 280, every: int = 3) -> Clip:
    """Play one evaluation turn with ``driver`` and draw every ``every``-th step (and the last)."""
    machine = TurnMachine(task, TurnConfig(mode="eval", seed=int(seed), teacher_steps=1,
                                           student_steps=steps))
    tick = machine.start()
    goal = machine.outcome.require_goal().copy()
    rings: list[np.ndarray] = []
    rng = generator(int(seed), "actions")  # unused without exploration noise, but part of the call
    if teachers:  # the teachers drive from s0 first; restores are exact, so the turn's first tick stands
        rings = teacher_goals(task, machine.outcome.start_state, teachers, teacher_steps)
        task.set_goal(goal)
    trail = [tick.observation.achieved_goal.copy()]
    frames = [draw_frame(task, size, f"{label}, step 0 of {steps}", rings, trail)]
    while not tick.done:
        tick = machine.step(driver.act(tick.observation, 0.0, rng))
        trail.append(tick.observation.achieved_goal.copy())
        if not tick.done and tick.step % every == 0:
            frames.append(draw_frame(task, size, f"{label}, step {tick.step} of {steps}", rings, trail))
    success = bool(machine.outcome.success["student"])
    verdict = "reached the goal" if success else "missed the goal"
    steps_taken = machine.outcome.steps["student"]
    frames.extend([draw_frame(task, size, f"{label}: {verdict} in {steps_taken} steps", rings, trail)] * 10)
    return Clip(frames, success, steps_taken)


def write_gif(frames: Sequence[Image.Image], path: str | Path, fps: float = 10.0) -> Path:
    """Write ``frames`` as a looping GIF (``fps`` frames per second)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    first, *rest = frames
    first.save(path, save_all=True, append_images=rest, duration=int(1000 / fps), loop=0, optimize=True)
    return path
