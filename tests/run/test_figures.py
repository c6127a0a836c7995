"""The goal pictures: drawn over each task's goal space, written as PNG files and TensorBoard images."""

from __future__ import annotations

import sys
import threading

import numpy as np
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from mtasp.run.figures import FIGURE_NAMES, GoalFigures, coverage_cells, goal_space
from mtasp.tasks.catalog import make_task


def random_goals(task, count: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([task.sample_random_goal(rng) for _ in range(count)])


def draw_two_rounds(task, run_dir, writer=None) -> GoalFigures:
    figures = GoalFigures(task, run_dir, lambda: writer, recent_goals=5)
    teacher_goals = {k: list(random_goals(task, 12, seed=k)) for k in range(2)}
    eval_goals = random_goals(task, 10, seed=9)
    for episode in (2, 4):
        success = np.arange(10) < episode  # 2 then 4 goals reached
        figures.draw(episode, teacher_goals, eval_goals, success)
    return figures


def test_figures_reach_tensorboard_and_the_run_folder(fetch_reach, tmp_path):
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(tmp_path / "tensorboard"))
    figures = draw_two_rounds(fetch_reach, tmp_path, writer)
    writer.close()
    files = sorted(p.name for p in (tmp_path / "figures").glob("*.png"))
    assert files == sorted(f"{name}-{e:05d}.png" for name in FIGURE_NAMES for e in (2, 4))
    assert [p.name for p in figures.latest] == [f"{name}-00004.png" for name in FIGURE_NAMES]
    events = EventAccumulator(str(tmp_path / "tensorboard"), size_guidance={"images": 0})
    events.Reload()
    assert sorted(events.Tags()["images"]) == sorted(f"figures/{name}" for name in FIGURE_NAMES)
    for name in FIGURE_NAMES:
        images = events.Images(f"figures/{name}")
        assert [image.step for image in images] == [2, 4]
        assert all(image.encoded_image_string[:8] == b"\x89PNG\r\n\x1a\n" for image in images)
        assert images[0].width > 200
        assert images[0].height > 200


def test_fetch_reach_is_drawn_in_two_projections_and_driving_over_its_arena(fetch_reach):
    space = goal_space(fetch_reach)
    assert space.panels == ((0, 1), (0, 2))
    assert space.background is None
    pytest.importorskip("pybullet")
    driving = make_task("driving-block")
    try:
        space = goal_space(driving)
        assert space.panels == ((0, 1),)
        assert space.background is not None
        assert space.background.shape == driving.spec.map_grid.size
        assert space.background.any()
        assert not space.background.all()
    finally:
        driving.close()


def test_coverage_cells_mark_exactly_the_cells_holding_goals(fetch_reach):
    space = goal_space(fetch_reach)
    low, high = space.low, space.high
    corner = low + 0.01 * (high - low)
    cells = coverage_cells(space, np.stack([corner, high - 0.01 * (high - low)]), (0, 1))
    assert cells.shape == (space.bins[1], space.bins[0])
    assert cells.sum() == 2
    assert cells[0, 0]
    assert cells[-1, -1]


def test_drawing_on_a_worker_thread_leaves_pyplot_alone(fetch_reach, tmp_path):
    was_loaded = "matplotlib.pyplot" in sys.modules
    thread = threading.Thread(target=draw_two_rounds, args=(fetch_reach, tmp_path))
    thread.start()
    thread.join(timeout=120)
    assert not thread.is_alive()
    assert len(list((tmp_path / "figures").glob("*.png"))) == 6
    if not was_loaded:
        assert "matplotlib.pyplot" not in sys.modules
