"""``mtasp experiment report RESULTS``: cross-seed tables and plots of a results folder.

Writes next to the cell results (``RESULTS/``):

* ``report.md``: the grid's total CPU time, then one row per config: seeds, final success,
  the mean success of the last 3 evaluations (``late_success``: the end of the run with less of
  one evaluation's noise), AUC of the success curve over episodes, the budget to *sustained*
  90% on the episode, total-env-step (teacher plus student) and wall-time axes, final goal coverage, the
  intern's final success and the student-intern gap (paired by seed), the budget spent by
  the end on every axis, and the CPU time of the config's cells. Each
  estimate is the mean over seeds with its 95% bootstrap CI (:mod:`mtasp.experiment.stats`).
  A budget to sustained 90% is given only where every seed sustains 90%; otherwise the table
  says how many did.
* with ``--compare A:B`` (repeatable), a table of differences A - B of final success, late
  success, AUC and final goal coverage (where both have one: R2), paired by seed (the same seed of
  both configs, evaluated on the same goals: checked), each with the bootstrap CI of its mean:
  the direct test of "A beats B". With ``--against NAME=FOLDER``, ``NAME/CONFIG`` is a config
  of another results folder (another grid on the same seeds and goals), for comparisons only;
* ``report.json``: the same numbers, for scripts.
* ``success_vs_episodes.png``, ``success_vs_env_steps.png``, ``success_vs_wall_s.png``: mean
  success with its CI band per config (interns dotted; the scripted random policy and oracle as flat lines);
  ``coverage_vs_goals.png``: cumulative goal coverage against goals proposed;
  ``summary.png``: the end of the run per config, in spec order (R1-R3 at a glance): final
  success and AUC of the student, the intern's final success (an offline config's student *is*
  an offline intern) and the final goal coverage, each a mean with its CI bar; the scripted
  floor and ceiling as lines.
* with ``--compare``, ``differences.png``: each difference A - B (the claims at a glance), its
  mean with its CI bar and every seed's own difference as a dot, against zero.
"""

from __future__ import annotations

import io
import json
from collections import defaultdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

from mtasp.atomic import atomic_write
from mtasp.errors import UserError
from mtasp.experiment.results import LATE_EVALUATIONS, read_results
from mtasp.experiment.spec import SCRIPTED
from mtasp.experiment.stats import Estimate, aggregate, mean_ci

AXES = {"episode": "episodes (equal goals and updates)", "env_steps": "environment steps, teacher + student",
        "wall_s": "wall time (s)"}
PLOT_FILES = {"episode": "success_vs_episodes.png", "env_steps": "success_vs_env_steps.png",
              "wall_s": "success_vs_wall_s.png"}
DIFFERENCES_PLOT = "differences.png"
SUSTAINED = "sustained_90"
# the numbers --compare differences, with their column titles
LATE_TITLE = f"success, last {LATE_EVALUATIONS} evaluations"
PAIRED = {"final_success": "final success", "late_success": LATE_TITLE,
          "auc_episodes": "AUC (episodes)", "final_coverage": "final coverage"}

Rows = list[dict[str, float]]
Cells = list[tuple[dict[str, Any], Rows, Rows]]


def by_config(found: Cells, order: list[str] | None = None) -> dict[str, Cells]:
    """Cells grouped by config name, in ``order`` (the spec's configs now), else in the order each
    cell's spec had when it ran; configs ``order`` does not name come last."""
    place = {name: index for index, name in enumerate(order or [])}

    def key(cell: tuple[dict[str, Any], Rows, Rows]) -> tuple[int, int, int]:
        summary = cell[0]
        return place.get(summary["config"], len(place)), summary.get("order", 0), summary["seed"]

    groups: dict[str, Cells] = defaultdict(list)
    for cell in sorted(found, key=key):
        groups[cell[0]["config"]].append(cell)
    return dict(groups)


def config_stats(group: Cells) -> dict[str, Any]:
    """The cross-seed numbers of one config."""
    summaries = [summary for summary, _, _ in group]
    stats: dict[str, Any] = {"seeds": [s["seed"] for s in summaries], "kind": summaries[0]["kind"]}
    stats["final_success"] = mean_ci([s["final_success"] for s in summaries])
    stats["late_success"] = mean_ci([s["late_success"] for s in summaries])
    stats["auc_episodes"] = mean_ci([s["auc_episodes"] for s in summaries])
    coverage = [s["final_coverage"] for s in summaries if s.get("final_coverage") is not None]
    stats["final_coverage"] = mean_ci(coverage)
    reached = [s[SUSTAINED] for s in summaries if s.get(SUSTAINED)]
    stats["sustained_reached"] = len(reached)
    for axis in AXES:
        stats[f"sustained_{axis}"] = mean_ci([r[axis] for r in reached]) if len(reached) == len(summaries) \
            else None
        stats[f"final_{axis}"] = mean_ci([s["final_budget"][axis] or 0.0 for s in summaries])
    stats["cpu_s_total"] = sum(s.get("cpu_s") or 0.0 for s in summaries)
    if all("intern_final_success" in s for s in summaries):
        stats["intern_final_success"] = mean_ci([s["intern_final_success"] for s in summaries])
        stats["intern_late_success"] = mean_ci([s["intern_late_success"] for s in summaries])
        stats["student_intern_gap"] = mean_ci([s["final_success"] - s["intern_final_success"]
                                               for s in summaries])
    return stats


def _cell(value: Estimate | None, digits: int = 2) -> str:
    return "-" if value is None or value.n == 0 else value.format(digits)


def markdown_table(groups: dict[str, dict[str, Any]]) -> str:
    """The report's table (see the module docstring)."""
    head = (f"| config | seeds | final success | {LATE_TITLE} | AUC (episodes) "
            "| episodes to sustained 90% "
            "| env steps to sustained 90% | wall s to sustained 90% | final coverage | intern final success "
            "| student - intern | episodes | env steps | wall s | CPU s (all seeds) |")
    lines = [head, "|" + "---|" * head.count(" | ") + "---|"]
    for name, s in groups.items():
        n = len(s["seeds"])
        sustained = [_cell(s[f"sustained_{axis}"], 0) if s[f"sustained_{axis}"] is not None
                     else f"{s['sustained_reached']}/{n} seeds reach it" for axis in AXES]
        lines.append(" | ".join([
            f"| {name}", str(n), _cell(s["final_success"]), _cell(s["late_success"]),
            _cell(s["auc_episodes"]), *sustained,
            _cell(s["final_coverage"]), _cell(s.get("intern_final_success")),
            _cell(s.get("student_intern_gap")),
            f"{s['final_episode'].mean:.0f}", f"{s['final_env_steps'].mean:.0f}",
            f"{s['final_wall_s'].mean:.0f}", f"{s['cpu_s_total']:.0f} |"]))
    return "\n".join(lines) + "\n"


def paired_differences(groups: dict[str, Cells], pairs: list[tuple[str, str]]) -> dict[str, dict]:
    """For each (A, B): the mean difference A - B over the seeds both have, with its CI.

    ``NAME.intern`` stands for the live intern of config NAME (e.g. ``N1-offline:N1.intern``).
    A seed whose two cells were evaluated on different turns is an error, not a difference.
    """
    out = {}
    for a, b in pairs:
        left, right = _side(groups, a, f"{a}:{b}"), _side(groups, b, f"{a}:{b}")
        seeds = sorted(set(left) & set(right))
        _check_same_turns(left, right, seeds, f"{a}:{b}")
        values = {key: _paired(left, right, seeds, key) for key in PAIRED}
        out[f"{a} - {b}"] = {"seeds": seeds, **{key: mean_ci(v) for key, v in values.items()},
                             "per_seed": values}
    return out


def _paired(left: dict[int, dict[str, Any]], right: dict[int, dict[str, Any]],
            seeds: list[int], key: str) -> list[float]:
    """The per-seed differences left - right of ``key``, over the seeds where both have it
    (in seed order)."""
    out = []
    for seed in seeds:
        a, b = left[seed][key], right[seed][key]
        if a is not None and b is not None:
            out.append(a - b)
    return out


def _check_same_turns(left: dict[int, dict[str, Any]], right: dict[int, dict[str, Any]], seeds: list[int],
                      pair: str) -> None:
    for seed in seeds:
        a, b = left[seed]["evaluated_on"], right[seed]["evaluated_on"]
        if a is not None and b is not None and a != b:
            raise UserError(f"--compare {pair}: at seed {seed} the two cells were evaluated on different "
                            "turns (task, horizon or evaluation seeds differ), so their "
                            "difference is not paired")


def _side(groups: dict[str, Cells], name: str, pair: str) -> dict[int, dict[str, Any]]:
    """Seed -> the PAIRED numbers of config ``name`` (or of its intern, ``NAME.intern``)."""
    config, intern = (name.removesuffix(".intern"), True) if name.endswith(".intern") else (name, False)
    if config not in groups:
        raise UserError(f"--compare {pair}: no config '{config}' in the results; "
                        f"configs: {', '.join(groups)}")
    if intern and "intern_final_success" not in groups[config][0][0]:
        raise UserError(f"--compare {pair}: config '{config}' has no intern")
    prefix = "intern_" if intern else ""
    # an intern proposes no goals: coverage is the run's, compared only between runs
    return {s["seed"]: {"evaluated_on": s.get("evaluated_on"),
                        **{key: None if intern and key == "final_coverage" else s.get(prefix + key)
                           for key in PAIRED}} for s, _, _ in groups[config]}


def differences_table(differences: dict[str, dict]) -> str:
    lines = [f"| difference (paired by seed) | seeds | {' | '.join(PAIRED.values())} |",
             "|---|---|" + "---|" * len(PAIRED)]
    for name, d in differences.items():
        cells = [name, str(len(d["seeds"])), *(_cell(d[key]) for key in PAIRED)]
        lines.append(f"| {' | '.join(cells)} |")
    return "\n".join(lines) + "\n"


def _curves(group: Cells, axis: str, key: str) -> list[tuple[np.ndarray, np.ndarray]]:
    curves = []
    for _, rows, _ in group:
        points = [(row[axis], row[key]) for row in rows if axis in row and key in row]
        if points:
            curves.append((np.array([x for x, _ in points]), np.array([y for _, y in points])))
    return curves


def plot_axis(groups: dict[str, Cells], axis: str, out: Path) -> None:
    """Success (mean and CI band per config) against one budget axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, ax = plt.subplots(figsize=(8, 5))
    for index, (name, group) in enumerate(groups.items()):
        color = f"C{index % 10}"
        series = (("success_rate", "-", name), ("intern_success_rate", ":", f"{name} intern"))
        for key, style, label in series:
            curves = _curves(group, axis, key)
            if not curves:
                continue
            if group[0][0]["kind"] in SCRIPTED:
                level = mean_ci([y[-1] for _, y in curves]).mean
                ax.axhline(level, color=color, linestyle="--", label=f"{label} ({level:.2f})")
                continue
            x, (mean, low, high) = aggregate(curves)
            ax.plot(x, mean, style, color=color, label=label)
            ax.fill_between(x, low, high, color=color, alpha=0.15)
    ax.set(xlabel=AXES[axis], ylabel="success rate on the evaluation goals", ylim=(-0.02, 1.02),
           title=f"Success against {AXES[axis]} (mean, 95% bootstrap CI)")
    _save(figure, ax, out)


def plot_coverage(groups: dict[str, Cells], out: Path) -> None:
    """Cumulative goal coverage against goals proposed (mean and CI band per config)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, ax = plt.subplots(figsize=(8, 5))
    for index, (name, group) in enumerate(groups.items()):
        curves = []
        for _, _, metrics in group:
            points = [(row["goals_proposed"], row["coverage"]) for row in metrics
                      if "goals_proposed" in row and "coverage" in row]
            if points:
                curves.append((np.array([x for x, _ in points]), np.array([y for _, y in points])))
        if not curves:
            continue
        x, (mean, low, high) = aggregate(curves)
        ax.plot(x, mean, color=f"C{index % 10}", label=name)
        ax.fill_between(x, low, high, color=f"C{index % 10}", alpha=0.15)
    ax.set(xlabel="goals proposed", ylabel="fraction of goal-grid cells covered",
           title="Cumulative goal coverage (mean, 95% bootstrap CI)")
    _save(figure, ax, out)


SUMMARY_PANELS = (("final_success", "student final success"), ("auc_episodes", "student AUC (episodes)"),
                  ("intern_final_success", "intern final success"), ("final_coverage", "final goal coverage"))


def plot_summary(numbers: dict[str, dict[str, Any]], out: Path) -> None:
    """The end of the run per config (see the module docstring), one panel per number."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(SUMMARY_PANELS), figsize=(4 * len(SUMMARY_PANELS), 4.2))
    scripted = {name: s for name, s in numbers.items() if s["kind"] in SCRIPTED}
    learners = [name for name, s in numbers.items() if s["kind"] not in SCRIPTED]
    for ax, (key, title) in zip(axes, SUMMARY_PANELS, strict=True):
        for position, name in enumerate(learners):
            estimate = _summary_estimate(numbers[name], key)
            if estimate is not None and estimate.n:
                ax.errorbar([position], [estimate.mean], yerr=[[estimate.mean - estimate.low],
                                                              [estimate.high - estimate.mean]],
                            fmt="o", color="C0", capsize=4)
        if key in ("final_success", "auc_episodes", "intern_final_success"):
            for index, (name, s) in enumerate(scripted.items()):
                level = s["final_success"].mean
                ax.axhline(level, color=f"C{index + 1}", linestyle="--", label=f"{name} ({level:.2f})")
        ax.set_xticks(range(len(learners)), learners, rotation=45, ha="right", fontsize=8)
        ax.set(title=title, ylim=(-0.02, 1.02))
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize=7)
    figure.suptitle("At the end of the run (mean, 95% bootstrap CI over seeds)")
    figure.tight_layout()
    _write_png(figure, out)


def plot_differences(differences: dict[str, dict], out: Path) -> None:
    """Each paired difference A - B, one row per ``--compare``, one panel per number: the mean with
    its 95% CI bar, every seed's difference as a dot just below it, and zero (no difference) as a line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(differences)
    figure, axes = plt.subplots(1, len(PAIRED), sharey=True,
                                figsize=(4 * len(PAIRED), 1.2 + 0.45 * len(names)))
    for ax, (key, title) in zip(axes, PAIRED.items(), strict=True):
        for row, name in enumerate(names):
            estimate, seeds = differences[name][key], differences[name]["per_seed"][key]
            if not estimate.n:
                continue
            ax.errorbar([estimate.mean], [row], xerr=[[estimate.mean - estimate.low],
                                                      [estimate.high - estimate.mean]],
                        fmt="o", color="C0", capsize=4)
            ax.plot(seeds, [row + 0.22] * len(seeds), ".", color="C3", markersize=5)  # just below its bar
        ax.axvline(0.0, color="grey", linewidth=1)
        ax.set_yticks(range(len(names)), names, fontsize=8)
        ax.set(title=title, ylim=(len(names) - 0.5, -0.5))
        ax.grid(alpha=0.3)
    figure.suptitle("Paired differences A - B (mean, 95% bootstrap CI over seeds; red dots: each seed)")
    figure.tight_layout()
    _write_png(figure, out)


def _summary_estimate(stats: dict[str, Any], key: str) -> Estimate | None:
    """``key`` of one config for the summary plot: an offline config's student is an intern."""
    if stats["kind"] == "offline":
        if key == "intern_final_success":
            return stats["final_success"]
        return stats[key] if key == "final_coverage" else None
    value = stats.get(key)
    return value if isinstance(value, Estimate) else None


def _save(figure: Figure, ax: Axes, out: Path) -> None:
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8)
    figure.tight_layout()
    _write_png(figure, out)


def _write_png(figure: Figure, out: Path) -> None:
    import matplotlib.pyplot as plt

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=100)
    plt.close(figure)
    atomic_write(out, buffer.getvalue(), durable=False)


def write_report(results: Path, out: Path | None = None, compare: list[tuple[str, str]] | None = None,
                 order: list[str] | None = None, against: dict[str, Path] | None = None) -> Path:
    """Aggregate ``results`` into report.md, report.json and the plots (in ``out``, default ``results``).

    ``order``: the configs' order in tables and legends (the spec's; default: the order the
    cells' spec had when they ran, which a config added later to the spec may have shifted).
    ``against``: name -> another results folder, whose configs ``compare`` may name as
    ``NAME/CONFIG`` (they appear in the differences only).
    """
    found = read_results(results)
    if not found:
        raise UserError(f"{results}: no finished cell (no */seed*/summary.json)")
    out = out or results
    out.mkdir(parents=True, exist_ok=True)
    groups = by_config(found, order)
    numbers = {name: config_stats(group) for name, group in groups.items()}
    cpu = sum(stats["cpu_s_total"] for stats in numbers.values())
    text = ["# Results\n", f"{len(found)} cells from `{results}`; mean over seeds [95% bootstrap CI]. "
            f"Compute: {cpu / 3600:.2f} CPU hours in all (the in-process cells' own CPU time).\n",
            markdown_table(numbers)]
    if compare:
        differences = paired_differences({**groups, **_other_grids(against or {})}, compare)
        numbers["differences"] = differences
        text += ["## Paired differences\n", *_against_note(against or {}), differences_table(differences)]
    atomic_write(out / "report.md", "\n".join(text).encode(), durable=False)
    atomic_write(out / "report.json", (json.dumps(numbers, indent=1, default=_plain) + "\n").encode(),
                 durable=False)
    for axis in AXES:
        plot_axis(groups, axis, out / PLOT_FILES[axis])
    plot_coverage(groups, out / "coverage_vs_goals.png")
    plot_summary({name: s for name, s in numbers.items() if name != "differences"}, out / "summary.png")
    if compare:
        plot_differences(numbers["differences"], out / DIFFERENCES_PLOT)
    else:  # a figure left by an earlier report with other compares would contradict this one
        (out / DIFFERENCES_PLOT).unlink(missing_ok=True)
    return out / "report.md"


def _other_grids(against: dict[str, Path]) -> dict[str, Cells]:
    """The cells of each other results folder, their configs named ``NAME/CONFIG``."""
    groups = {}
    for name, folder in against.items():
        found = read_results(folder)
        if not found:
            raise UserError(f"--against {name}={folder}: no finished cell (no */seed*/summary.json)")
        groups.update({f"{name}/{config}": cells for config, cells in by_config(found).items()})
    return groups


def _against_note(against: dict[str, Path]) -> list[str]:
    return [f"`{name}/CONFIG` is config CONFIG of `{folder}`, paired by seed on the same evaluation turns.\n"
            for name, folder in against.items()]


def _plain(value: Any) -> Any:
    if isinstance(value, Estimate):
        return {"mean": value.mean, "low": value.low, "high": value.high, "n": value.n}
    raise TypeError(f"not JSON: {value!r}")
