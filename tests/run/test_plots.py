"""The run plot: drawn without pyplot, so it leaves the process's backend alone and runs on threads."""

from __future__ import annotations

import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from mtasp.run.metrics import MetricsLog
from mtasp.run.plots import plot_run

PNG = b"\x89PNG\r\n\x1a\n"


def a_run(run_dir: Path) -> Path:
    run_dir.mkdir(exist_ok=True)
    metrics = MetricsLog(run_dir, tensorboard=False)
    for episode in range(1, 4):
        metrics.add("metrics", {"episode": episode, "coverage": 0.1 * episode, "coverage_teacher_0": 0.05})
        metrics.add("eval", {"episode": episode, "success_rate": 0.2 * episode})
    metrics.close()
    return run_dir


def test_plotting_leaves_the_processs_matplotlib_backend_alone(tmp_path: Path):
    a_run(tmp_path)
    script = ("import sys, matplotlib\n"
              "matplotlib.use('svg')\n"
              "from mtasp.run.plots import plot_run\n"
              f"plot_run({str(tmp_path)!r})\n"
              "print(matplotlib.get_backend(), 'matplotlib.pyplot' in sys.modules)\n")
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["svg", "False"]
    assert (tmp_path / "plot.png").read_bytes()[:8] == PNG


def test_plots_drawn_on_several_threads_at_once_are_whole(tmp_path: Path):
    runs = [a_run(tmp_path / f"run{i}") for i in range(3)]
    with ThreadPoolExecutor(len(runs)) as pool:
        drawn = [pool.submit(plot_run, run) for run in runs]
        for future in drawn:
            future.result(timeout=60)  # a plot that failed on its thread raises here
    assert all((run / "plot.png").read_bytes()[:8] == PNG for run in runs)
