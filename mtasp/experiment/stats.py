"""Cross-seed statistics of evaluation curves: bootstrap CIs, AUC, the budget to a *sustained* threshold.

* :func:`mean_ci`: the mean over seeds and its 95% confidence interval, a percentile bootstrap
  from ``scipy.stats.bootstrap`` (10,000 resamples, a fixed generator so a report is
  reproducible); no hand-rolled statistics.
* :func:`auc`: the area under a success curve over its budget range, divided by that range
  (the mean success over the run: 1.0 is success from the first evaluation on).
* :func:`sustained_index`: the first evaluation after which success never falls below the
  threshold again (a first crossing that drops back does not count).
* :func:`aggregate`: curves of several seeds on one axis, mean and CI per point; where the
  seeds' budgets differ (env steps, wall time) each curve is interpolated on a common grid
  that stops at the shortest seed's budget (no extrapolation).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

CONFIDENCE = 0.95
RESAMPLES = 10_000


@dataclass(frozen=True)
class Estimate:
    """A mean over seeds with its confidence interval."""

    mean: float
    low: float
    high: float
    n: int

    def format(self, digits: int = 2) -> str:
        if self.n == 0:
            return "-"
        if self.n == 1:  # one seed has no spread to resample: printing [x, x] would look like certainty
            return f"{self.mean:.{digits}f} (1 seed, no CI)"
        return f"{self.mean:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"


def mean_ci(values: np.ndarray | list[float], confidence: float = CONFIDENCE, seed: int = 0) -> Estimate:
    """The mean of ``values`` (one per seed) and its bootstrap confidence interval."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return Estimate(float("nan"), float("nan"), float("nan"), 0)
    mean = float(values.mean())
    if values.size < 2 or np.all(values == values[0]):
        return Estimate(mean, mean, mean, int(values.size))  # no spread: the bootstrap is degenerate
    result = stats.bootstrap((values,), np.mean, confidence_level=confidence, n_resamples=RESAMPLES,
                             method="percentile", random_state=np.random.default_rng(seed))
    interval = result.confidence_interval
    return Estimate(mean, float(interval.low), float(interval.high), int(values.size))


def mean_ci_columns(values: np.ndarray, confidence: float = CONFIDENCE, seed: int = 0) -> np.ndarray:
    """Per column of ``values`` (seeds x points): rows mean, low, high."""
    out = np.empty((3, values.shape[1]))
    for j in range(values.shape[1]):
        estimate = mean_ci(values[:, j], confidence, seed)
        out[:, j] = (estimate.mean, estimate.low, estimate.high)
    return out


def auc(x: np.ndarray | list[float], y: np.ndarray | list[float]) -> float:
    """The area under ``y`` over ``x`` (trapezoids), divided by the range of ``x``."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.size < 2 or x[-1] <= x[0]:
        return float(y[-1]) if y.size else float("nan")
    return float(np.trapezoid(y, x) / (x[-1] - x[0]))


def sustained_index(y: np.ndarray | list[float], threshold: float = 0.9) -> int | None:
    """The first index from which ``y`` stays >= ``threshold`` to the end; None if it ends below."""
    below = np.flatnonzero(np.asarray(y, dtype=float) < threshold)
    if below.size == 0:
        return 0
    last = int(below[-1])
    return None if last == len(y) - 1 else last + 1


def aggregate(curves: list[tuple[np.ndarray, np.ndarray]], points: int = 60,
              seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Seeds' curves (x, y) on one axis -> (x, [mean, low, high] per x)."""
    xs = [np.asarray(x, dtype=float) for x, _ in curves]
    if all(x.shape == xs[0].shape and np.array_equal(x, xs[0]) for x in xs):
        grid = xs[0]
        values = np.stack([np.asarray(y, dtype=float) for _, y in curves])
    else:
        grid = np.linspace(max(x[0] for x in xs), min(x[-1] for x in xs), points)
        values = np.stack([np.interp(grid, x, np.asarray(y, dtype=float)) for x, (_, y) in zip(xs, curves,
                                                                                          strict=True)])
    return grid, mean_ci_columns(values, seed=seed)
