"""The cross-seed statistics and the report, on synthetic inputs whose answers are known."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mtasp.errors import UserError
from mtasp.experiment.report import write_report
from mtasp.experiment.results import collect, read_results
from mtasp.experiment.spec import Cell, GridConfig
from mtasp.experiment.stats import aggregate, auc, mean_ci, sustained_index
from mtasp.run.metrics import MetricsLog


def test_the_bootstrap_interval_of_a_mean_matches_the_normal_theory() -> None:
    values = np.random.default_rng(3).normal(3.0, 1.0, size=4000)
    estimate = mean_ci(values)
    half_width = 1.96 * values.std(ddof=1) / np.sqrt(values.size)  # the CLT interval
    assert estimate.mean == pytest.approx(values.mean())
    assert estimate.low == pytest.approx(values.mean() - half_width, abs=0.2 * half_width)
    assert estimate.high == pytest.approx(values.mean() + half_width, abs=0.2 * half_width)
    assert mean_ci(values).low == estimate.low  # a fixed generator: the same report twice


def test_identical_seeds_give_a_zero_width_interval_and_no_seed_none() -> None:
    assert (mean_ci([0.9] * 5).low, mean_ci([0.9] * 5).high) == (0.9, 0.9)
    assert mean_ci([]).n == 0
    assert mean_ci([]).format() == "-"
    assert mean_ci([0.54]).format() == "0.54 (1 seed, no CI)"
    assert mean_ci([0.9] * 5).format() == "0.90 [0.90, 0.90]"  # five seeds that agree: a real, empty spread


def test_auc_is_the_mean_success_over_the_budget_range() -> None:
    x = np.linspace(0, 100, 11)
    assert auc(x, x / 100) == pytest.approx(0.5)
    assert auc([0, 1, 3], [0, 1, 1]) == pytest.approx((0.5 + 2) / 3)
    assert auc([0], [0.7]) == pytest.approx(0.7)


def test_sustained_is_the_first_evaluation_after_which_success_never_drops_below() -> None:
    assert sustained_index([0.0, 0.95, 0.5, 0.92, 0.95, 1.0]) == 3   # the first crossing at 1 drops back
    assert sustained_index([0.95, 0.9, 1.0]) == 0
    assert sustained_index([0.0, 0.95, 0.89]) is None                # ends below: never sustained
    assert sustained_index([0.0, 0.5], threshold=0.5) == 1


def test_curves_on_different_budgets_meet_on_a_grid_that_stops_at_the_shortest() -> None:
    same_x, (mean, _low, _high) = aggregate([(np.array([0, 10]), np.array([0.0, 1.0])),
                                           (np.array([0, 10]), np.array([0.0, 0.5]))])
    assert list(same_x) == [0, 10]
    assert mean.tolist() == [0.0, 0.75]
    grid, (mean, _, _) = aggregate([(np.array([0, 100]), np.array([0.0, 1.0])),
                                    (np.array([0, 50]), np.array([0.0, 1.0]))], points=3)
    assert grid.tolist() == [0.0, 25.0, 50.0]
    assert mean.tolist() == pytest.approx([0.0, (0.25 + 0.5) / 2, (0.5 + 1.0) / 2])


def _fake_run(folder: Path, success: list[float], intern: list[float] | None = None,
              coverage: float = 0.01) -> Path:
    """A run folder as mtasp local leaves it: evaluations every 10 episodes, 16 goals each."""
    folder.mkdir(parents=True)
    (folder / "config.yaml").write_text("task: fetch-reach\n")
    log = MetricsLog(folder, tensorboard=False)
    for i, rate in enumerate(success):
        row = {"episode": 10 * i, "goals_proposed": 160 * i, "env_steps": 1000 * i, "wall_s": 2.0 * i,
               "cpu_s": 180.0 * i, "success_rate": rate, "goal_coverage": coverage * i}
        if intern is not None:
            row["intern_success_rate"] = intern[i]
        log.add("eval", row)
        if i:
            log.add("metrics", {"episode": 10 * i, "trials": 160, "coverage": coverage * i})
    log.close()
    return folder


def test_the_report_of_a_synthetic_grid_has_the_known_numbers(tmp_path: Path) -> None:
    results = tmp_path / "results"
    rising = GridConfig(name="rising", teachers=1)
    flaky = GridConfig(name="flaky", baseline="no_curriculum")
    for seed in range(5):
        curve = [0.0, 0.5, 0.95, 0.92, 1.0]                              # sustained from episode 20
        run = _fake_run(tmp_path / "runs" / f"r{seed}", curve, intern=[0.0, 0.2, 0.4, 0.6, 0.8])
        collect(Cell(rising, seed, None, order=0), run, results / "rising" / f"seed{seed}")
        late = [0.0, 0.95, 0.5, 0.5 if seed == 0 else 0.95, 0.6 if seed == 0 else 0.91]
        run = _fake_run(tmp_path / "runs" / f"f{seed}", late, coverage=0.005)
        collect(Cell(flaky, seed, None, order=1), run, results / "flaky" / f"seed{seed}")
    assert len(read_results(results)) == 10
    summary = json.loads((results / "rising" / "seed0" / "summary.json").read_text())
    assert summary["sustained_90"]["episode"] == 20
    assert summary["sustained_90"]["env_steps"] == 2000
    assert summary["auc_episodes"] == pytest.approx(auc([0, 10, 20, 30, 40], [0.0, 0.5, 0.95, 0.92, 1.0]))
    report = write_report(results, compare=[("rising", "flaky"), ("rising.intern", "rising")])
    numbers = json.loads((results / "report.json").read_text())
    rising_stats = numbers["rising"]
    assert rising_stats["final_success"] == {"mean": 1.0, "low": 1.0, "high": 1.0, "n": 5}
    assert rising_stats["late_success"]["mean"] == pytest.approx((0.95 + 0.92 + 1.0) / 3)
    assert rising_stats["intern_late_success"]["mean"] == pytest.approx((0.4 + 0.6 + 0.8) / 3)
    flaky_late = (0.5 + 0.5 + 0.6 + 4 * (0.5 + 0.95 + 0.91)) / 15              # the last 3 evaluations
    assert numbers["flaky"]["late_success"]["mean"] == pytest.approx(flaky_late)
    assert rising_stats["sustained_episode"]["mean"] == 20
    assert rising_stats["student_intern_gap"]["mean"] == pytest.approx(0.2)
    assert numbers["flaky"]["sustained_reached"] == 4
    assert numbers["flaky"]["sustained_episode"] is None
    assert numbers["flaky"]["final_success"]["mean"] == pytest.approx((0.6 + 4 * 0.91) / 5)
    difference = numbers["differences"]["rising - flaky"]
    assert difference["seeds"] == [0, 1, 2, 3, 4]
    assert difference["final_success"]["mean"] == pytest.approx(1.0 - (0.6 + 4 * 0.91) / 5)
    assert difference["final_coverage"]["mean"] == pytest.approx(0.04 - 0.02)   # R2: paired by seed too
    assert difference["per_seed"]["final_success"] == pytest.approx([1.0 - 0.6] + [1.0 - 0.91] * 4)
    assert difference["late_success"]["mean"] == pytest.approx((0.95 + 0.92 + 1.0) / 3 - flaky_late)
    gap = numbers["differences"]["rising.intern - rising"]
    assert (gap["final_success"]["mean"], gap["final_success"]["low"], gap["final_success"]["high"]) \
        == pytest.approx((-0.2, -0.2, -0.2))
    assert gap["final_coverage"]["n"] == 0                                   # an intern proposes no goals
    assert gap["late_success"]["mean"] == pytest.approx((0.4 + 0.6 + 0.8 - 0.95 - 0.92 - 1.0) / 3)
    with pytest.raises(UserError, match="config 'flaky' has no intern"):
        write_report(results, compare=[("flaky.intern", "rising")])
    table = report.read_text()
    assert "Compute: 2.00 CPU hours" in table                           # 10 cells of 4 x 180 CPU s
    assert "| rising - flaky | 5 |" in table
    assert "| rising | 5 | 1.00 [1.00, 1.00] |" in table
    assert "4/5 seeds reach it" in table
    assert table.index("| rising") < table.index("| flaky")                # the spec's order
    reordered = write_report(results, tmp_path / "reordered", order=["flaky", "rising"]).read_text()
    assert reordered.index("| flaky") < reordered.index("| rising")        # the spec's order now
    for name in ("success_vs_episodes.png", "success_vs_env_steps.png", "success_vs_wall_s.png",
                 "coverage_vs_goals.png", "summary.png", "differences.png"):
        assert (results / name).stat().st_size > 0
    write_report(results)                                                 # no --compare this time:
    assert not (results / "differences.png").exists()                     # no stale differences figure


def test_a_finished_cell_without_evaluations_is_named_not_divided_by(tmp_path: Path) -> None:
    results = tmp_path / "results"
    run = _fake_run(tmp_path / "run", [0.0, 0.5])
    collect(Cell(GridConfig(name="a", teachers=1), 1, None, order=0), run, results / "a" / "seed1")
    evaluations = results / "a" / "seed1" / "eval.csv"
    evaluations.write_text(evaluations.read_text().splitlines()[0] + "\n")  # the header alone
    with pytest.raises(UserError, match=r"eval\.csv holds no evaluations"):
        read_results(results)
    assert (results / "a" / "seed1" / "summary.json").is_file()  # nothing of the cell is lost


def test_compare_against_another_grid_pairs_by_seed_on_the_same_turns_only(tmp_path: Path) -> None:
    """``--against map=FOLDER``: ``map/CONFIG`` pairs with this grid's cells seed by seed, and a
    pair evaluated on other turns (here another horizon) is refused, naming the seed."""
    base, other, shifted = (tmp_path / name for name in ("base", "other", "shifted"))
    config = GridConfig(name="N4", teachers=4)
    for seed in range(3):
        for results, curve, steps in ((base, [0.0, 0.8], 100), (other, [0.0, 0.5 + 0.1 * seed], 100),
                                      (shifted, [0.0, 0.5], 50)):
            run = _fake_run(tmp_path / "runs" / f"{results.name}{seed}", curve)
            (run / "config.yaml").write_text(f"task: fetch-reach\nseed: {seed}\n"
                                             f"curriculum:\n  student_steps: {steps}\n")
            collect(Cell(config, seed, None, order=0), run, results / "N4" / f"seed{seed}")
    write_report(base, compare=[("N4", "map/N4")], against={"map": other})
    difference = json.loads((base / "report.json").read_text())["differences"]["N4 - map/N4"]
    assert difference["seeds"] == [0, 1, 2]
    assert difference["final_success"]["mean"] == pytest.approx(0.8 - 0.6)
    assert "config CONFIG of" in (base / "report.md").read_text()
    with pytest.raises(UserError, match="at seed 0 the two cells were evaluated on different turns"):
        write_report(base, compare=[("N4", "short/N4")], against={"short": shifted})
    with pytest.raises(UserError, match="no config 'map/N1'"):
        write_report(base, compare=[("N4", "map/N1")], against={"map": other})
