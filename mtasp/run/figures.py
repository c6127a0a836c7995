"""The goal pictures of a run: where each teacher's goals go, which goals the student reaches, coverage.

Three figures, drawn over the task's goal space (the arena's map for the driving tasks, the
x-y and x-z projections of the goal box for FetchReach-style tasks):

* ``teacher_goals``: each teacher's most recent valid goals, one colour per teacher;
* ``evaluation``: the evaluation goals (random goals, the same at every round), green where
  the student reached them and red where it did not;
* ``coverage``: for each teacher, the cells of the coverage grid its goals have reached.

:class:`GoalFigures` writes them to TensorBoard (``figures/NAME``, ``add_figure``) and as PNG
files in ``RUN_DIR/figures/`` (``NAME-EEEEE.png``, EEEEE = episodes trained). Drawing uses
``matplotlib.figure.Figure`` and the Agg canvas only, never pyplot's global state, so it is
safe on worker threads.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mtasp.atomic import atomic_write
from mtasp.tasks.base import GoalTask

if TYPE_CHECKING:  # matplotlib is imported where a figure is drawn: the trainer starts without it
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

FIGURES_DIR = "figures"
FIGURE_NAMES = ("teacher_goals", "evaluation", "coverage")
PANEL_INCHES = 4.0
MAX_PANELS_PER_ROW = 4  # the coverage figure wraps its teachers into rows of at most this many panels


@dataclass(frozen=True)
class GoalSpace:
    """How a task's goals are drawn: the panels (pairs of goal axes), their bounds, a background."""

    panels: tuple[tuple[int, int], ...]
    low: np.ndarray
    high: np.ndarray
    bins: tuple[int, ...]
    background: np.ndarray | None = None  # uint8[rows, cols]: the arena's walls, row 0 at the top
    background_extent: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 1.0)  # x0, x1, y0, y1
    labels: tuple[str, ...] = ("x", "y", "z")


def goal_space(task: GoalTask) -> GoalSpace:
    """The drawing of ``task``'s goal space: one (x, y) panel for 2-D goals, x-y and x-z for 3-D."""
    grid = task.coverage_grid
    low, high = np.asarray(grid.low, float), np.asarray(grid.high, float)
    dims = len(grid.bins)
    panels = ((0, 1),) if dims == 2 else ((0, 1), (0, 2)) if dims >= 3 else ((0, 0),)
    background, grid_map = _arena_map(task), task.spec.map_grid
    extent = (0.0, 1.0, 0.0, 1.0)
    if grid_map is not None:
        (x0, y0), (x1, y1) = grid_map.low, grid_map.high
        extent = (float(x0), float(x1), float(y0), float(y1))
    return GoalSpace(panels, low, high, tuple(grid.bins), background, extent)


def _arena_map(task: GoalTask) -> np.ndarray | None:
    """The walls of a map task's arena (rasterised over the occupancy map's grid), if it has one."""
    arena, grid = getattr(task, "arena", None), task.spec.map_grid
    if arena is None or grid is None or not hasattr(arena, "static_boxes"):
        return None
    from mtasp.tasks.driving.geometry import rasterize_boxes

    return rasterize_boxes(grid, np.asarray(arena.static_boxes))


def _panel_axes(figure: Figure, space: GoalSpace, rows: int, block: int,
                blocks_per_row: int = 1) -> list[Axes]:
    """The axes of block ``block`` (one set of panels) in a grid of ``rows`` x ``blocks_per_row`` blocks,
    bounded to the goal space, the arena map behind the (x, y) panel."""
    axes = []
    columns = blocks_per_row * len(space.panels)
    for offset, (i, j) in enumerate(space.panels):
        ax = figure.add_subplot(rows, columns, block * len(space.panels) + offset + 1)
        if space.background is not None and (i, j) == (0, 1):
            ax.imshow(
                space.background,
                cmap="Greys",
                vmin=0,
                vmax=2,
                alpha=0.8,
                interpolation="nearest",
                extent=space.background_extent,
            )
            ax.set(xlim=space.background_extent[:2], ylim=space.background_extent[2:])
        else:
            ax.set(xlim=(space.low[i], space.high[i]), ylim=(space.low[j], space.high[j]))
        ax.set(xlabel=space.labels[i], ylabel=space.labels[j], aspect="equal")
        axes.append(ax)
    return axes


def _scatter(axes: list[Axes], space: GoalSpace, goals: np.ndarray, **style: Any) -> None:
    goals = np.asarray(goals, float).reshape(-1, len(space.bins))
    for ax, (i, j) in zip(axes, space.panels, strict=True):
        ax.scatter(goals[:, i], goals[:, j], **style)


def _new_figure(space: GoalSpace, rows: int = 1, blocks_per_row: int = 1) -> Figure:
    from matplotlib.figure import Figure

    width = PANEL_INCHES * len(space.panels) * blocks_per_row + 1.0
    return Figure(figsize=(width, PANEL_INCHES * rows), dpi=80)


def teacher_goals_figure(
    space: GoalSpace, teacher_goals: Mapping[int, Sequence[np.ndarray]], recent: int, title: str
) -> Figure:
    """Each teacher's ``recent`` newest valid goals, one colour per teacher."""
    figure = _new_figure(space)
    axes = _panel_axes(figure, space, 1, 0)
    for k in sorted(teacher_goals):
        goals = list(teacher_goals[k])[-recent:]
        if goals:
            _scatter(
                axes, space, np.asarray(goals), s=10, alpha=0.6, color=f"C{k % 10}", label=f"teacher {k}"
            )
    if any(teacher_goals.values()):
        axes[-1].legend(loc="upper right", fontsize=7, markerscale=1.5)
    figure.suptitle(f"{title}\neach teacher's newest valid goals (up to {recent})", fontsize=9)
    figure.tight_layout()
    return figure


def evaluation_figure(space: GoalSpace, goals: np.ndarray, success: np.ndarray, title: str) -> Figure:
    """The evaluation goals, green where the student reached them, red where it did not."""
    figure = _new_figure(space)
    axes = _panel_axes(figure, space, 1, 0)
    goals, success = np.asarray(goals, float).reshape(-1, len(space.bins)), np.asarray(success, bool)
    _scatter(axes, space, goals[success], s=18, color="tab:green", label=f"reached ({success.sum()})")
    _scatter(
        axes, space, goals[~success], s=18, color="tab:red", marker="x", label=f"missed ({(~success).sum()})"
    )
    axes[-1].legend(loc="upper right", fontsize=7)
    rate = float(success.mean()) if len(success) else 0.0
    figure.suptitle(f"{title}\nstudent on {len(success)} evaluation goals, success {rate:.2f}", fontsize=9)
    figure.tight_layout()
    return figure


def coverage_cells(space: GoalSpace, goals: np.ndarray, panel: tuple[int, int]) -> np.ndarray:
    """``bool[bins[j], bins[i]]``: the coverage-grid cells, projected on ``panel``, holding a goal."""
    i, j = panel
    bins = np.asarray(space.bins)
    cells = np.zeros((bins[j], bins[i]), dtype=bool)
    goals = np.asarray(goals, float).reshape(-1, len(space.bins))
    if len(goals):
        index = np.clip(
            np.floor((goals - space.low) / (space.high - space.low) * bins).astype(int), 0, bins - 1
        )
        cells[index[:, j], index[:, i]] = True
    return cells


def coverage_figure(
    space: GoalSpace,
    teacher_goals: Mapping[int, Sequence[np.ndarray]],
    coverage: Mapping[int, float],
    title: str,
) -> Figure:
    """Per teacher, the coverage-grid cells its goals reached (projected for 3-D goals), in rows of blocks."""
    from matplotlib.colors import ListedColormap

    teachers = sorted(teacher_goals) or [0]
    per_row = min(len(teachers), max(1, MAX_PANELS_PER_ROW // len(space.panels)))
    rows = -(-len(teachers) // per_row)
    figure = _new_figure(space, rows, per_row)
    for block, k in enumerate(teachers):
        axes = _panel_axes(figure, space, rows, block, per_row)
        goals = np.asarray(list(teacher_goals.get(k, [])), float)
        for ax, panel in zip(axes, space.panels, strict=True):
            i, j = panel
            cells = coverage_cells(space, goals, panel)
            ax.imshow(
                np.where(cells, 1.0, np.nan)[::-1],
                cmap=ListedColormap([f"C{k % 10}"]),  # the teacher's colour, as in teacher_goals
                vmin=0,
                vmax=1,
                alpha=0.7,
                interpolation="nearest",
                extent=(float(space.low[i]), float(space.high[i]), float(space.low[j]), float(space.high[j])),
            )
        axes[0].set_title(f"teacher {k}: coverage {coverage.get(k, 0.0):.3f}", fontsize=9)
    figure.suptitle(f"{title}\ngoal coverage per teacher (cells reached)", fontsize=9)
    figure.tight_layout()
    return figure


def png_bytes(figure: Figure) -> bytes:
    """The figure as PNG, drawn on an Agg canvas of its own."""
    import io

    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(figure)
    buffer = io.BytesIO()
    canvas.print_png(buffer)
    return buffer.getvalue()


class GoalFigures:
    """Draws a run's goal pictures into TensorBoard (optional) and ``RUN_DIR/figures/``.

    ``writer`` gives the TensorBoard writer when a figure is drawn (None: none), so that a
    writer opened on first use (:attr:`mtasp.run.metrics.MetricsLog.writer`) is opened late.
    """

    def __init__(
        self, task: GoalTask, run_dir: str | Path, writer: Callable[[], Any] = lambda: None,
        recent_goals: int = 200
    ) -> None:
        self.space = goal_space(task)
        self.task_name = task.spec.name
        self.grid = task.coverage_grid
        self.folder = Path(run_dir) / FIGURES_DIR
        self.writer = writer
        self.recent_goals = recent_goals
        self.latest: list[Path] = []

    def draw(
        self,
        episode: int,
        teacher_goals: Mapping[int, Sequence[np.ndarray]],
        eval_goals: np.ndarray,
        eval_success: np.ndarray,
        coverage_goals: Mapping[int, Sequence[np.ndarray]] | None = None,
    ) -> list[Path]:
        """Draw the three figures for ``episode`` (episodes trained); the PNG files written.

        ``teacher_goals``: each teacher's valid goals (the newest ``recent_goals`` are drawn);
        ``coverage_goals``: all of them, for the coverage figure (default: ``teacher_goals``).
        """
        title = f"{self.task_name}, episode {episode}"
        every = (
            dict(teacher_goals)
            if coverage_goals is None
            else {**{k: [] for k in teacher_goals}, **coverage_goals}
        )
        coverage = {k: self.grid.coverage(np.asarray(list(g))) if len(g) else 0.0 for k, g in every.items()}
        figures = {
            "teacher_goals": teacher_goals_figure(self.space, teacher_goals, self.recent_goals, title),
            "evaluation": evaluation_figure(self.space, eval_goals, eval_success, title),
            "coverage": coverage_figure(self.space, every, coverage, title),
        }
        self.folder.mkdir(parents=True, exist_ok=True)
        paths, writer = [], self.writer()
        for name, figure in figures.items():
            path = self.folder / f"{name}-{episode:05d}.png"
            atomic_write(path, png_bytes(figure), durable=False)
            paths.append(path)
            if writer is not None:
                writer.add_figure(f"figures/{name}", figure, episode, close=False)
        if writer is not None:
            writer.flush()
        self.latest = paths
        return paths
