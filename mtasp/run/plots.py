"""The run plot: success rate on random goals, and goal coverage per teacher and overall.

``plot_run(RUN_DIR)`` reads ``eval.csv`` and ``metrics.csv`` and writes ``plot.png``
(atomically); ``mtasp plot RUN_DIR`` calls it.
"""

from __future__ import annotations

import io
from pathlib import Path

from mtasp.atomic import atomic_write
from mtasp.errors import UserError
from mtasp.run.metrics import read_table

PLOT_FILE = "plot.png"


def _series(rows: list[dict[str, str]], key: str) -> tuple[list[float], list[float]]:
    points = [(float(row["episode"]), float(row[key])) for row in rows if row.get(key, "") != ""]
    return [x for x, _ in points], [y for _, y in points]


def import_plotting() -> None:
    """Import what drawing a figure needs (about half a second), e.g. while a trainer waits for trials."""
    import matplotlib.backends.backend_agg
    import matplotlib.figure  # noqa: F401


def plot_run(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """Draw the run's success and coverage curves; return the PNG's path.

    A bare :class:`~matplotlib.figure.Figure` on its own Agg canvas, not pyplot: the process's
    backend stays as it is, and plots may be drawn on worker threads (the trainer's, the intern's).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    run_dir = Path(run_dir)
    evals, metrics = read_table(run_dir, "eval"), read_table(run_dir, "metrics")
    if not evals and not metrics:
        raise UserError(f"{run_dir}: no eval.csv or metrics.csv to plot (is it a run folder?)")
    figure = Figure(figsize=(11, 4))
    FigureCanvasAgg(figure)
    success_ax, coverage_ax = figure.subplots(1, 2)
    for key, label in (("success_rate", "student"), ("intern_success_rate", "intern")):
        x, y = _series(evals, key)
        if x:
            success_ax.plot(x, y, marker="o", label=label)
    success_ax.set(title="Success rate on random goals", xlabel="episodes trained", ylabel="success rate",
                   ylim=(-0.02, 1.02))
    teacher_keys = sorted({key for row in metrics for key in row if key.startswith("coverage_teacher_")},
                          key=lambda key: int(key.rsplit("_", 1)[1]))
    for key in teacher_keys:
        x, y = _series(metrics, key)
        coverage_ax.plot(x, y, linewidth=1, alpha=0.7, label=f"teacher {key.rsplit('_', 1)[1]}")
    x, y = _series(metrics, "coverage")
    if x:
        coverage_ax.plot(x, y, linewidth=2.5, color="black", label="all teachers")
    coverage_ax.set(title="Goal coverage (cumulative)", xlabel="episodes trained", ylabel="fraction of cells")
    for ax in (success_ax, coverage_ax):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize=8)
    figure.suptitle(run_dir.name)
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    path = Path(out) if out is not None else run_dir / PLOT_FILE
    atomic_write(path, buffer.getvalue(), durable=False)
    return path
