"""FetchReach learning curves: 1 teacher, 4 teachers (N * m = 4), and no curriculum.

Every run gets the same student budget (``--student-steps``, counted in the student's own
environment steps; the teachers' steps are counted and reported apart) and is evaluated
on the same random goals every ``--eval-every`` episodes (success rate = successes /
evaluation episodes). Outputs, under ``--out``:

* ``curves.csv``: one row per evaluation per run;
* ``curves.png``: success against student steps and against wall time (mean, min-max over seeds);
* ``runs/<config>-seed<k>/``: each run's folder (config.yaml, eval.csv, metrics.csv, goals.jsonl,
  checkpoint/).

    .venv/bin/python benchmarks/learning.py --json learning.json [--seeds 3] [--jobs 2] [--set KEY=VALUE]

Target: >= 90% success on random goals within 20,000 student steps. Anchors measured on
this machine with SB3 2.9.2 (3 seeds): TD3 without HER is still at 0% after 20k steps,
TD3 with HER reaches 90% after 5k-10k steps.
"""

from __future__ import annotations

import argparse
import csv
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import write_json

from mtasp.config.run import load_run_config

CONFIGS = {  # label -> overrides; every one sets 4 goals per episode
    "1 teacher": ["curriculum.mode=teachers", "curriculum.n_teachers=1", "curriculum.goals_per_teacher=4"],
    "4 teachers": ["curriculum.mode=teachers", "curriculum.n_teachers=4", "curriculum.goals_per_teacher=1"],
    "no curriculum": ["curriculum.mode=none", "curriculum.n_teachers=1", "curriculum.goals_per_teacher=4"],
}
ANCHORS = {"SB3 TD3 (no HER)": "0% after 20k steps", "SB3 TD3 + HER": "90% after 5k-10k steps"}
TARGET = 0.9


def run_one(label: str, seed: int, args: argparse.Namespace) -> list[dict]:
    import torch

    from mtasp.learning.loop import run_algorithm1

    torch.set_num_threads(1)  # one process per core (--jobs)
    overrides = ["task=fetch-reach", f"seed={seed}", "curriculum.episodes=100000",
                 f"curriculum.student_step_budget={args.student_steps}",
                 f"curriculum.eval_every={args.eval_every}", f"curriculum.eval_episodes={args.eval_episodes}",
                 *CONFIGS[label], *args.set]
    # a checkpoint at the end only: a timing run pays for no resume it will never make
    config = load_run_config(None, None, [*overrides, "checkpoint.every=100000"])
    out = Path(args.out) / "runs" / f"{label.replace(' ', '-')}-seed{seed}"
    rows = run_algorithm1(config, out_dir=out).rows
    print(f"done: {label}, seed {seed}: success {rows[-1]['success_rate']:.2f} at "
          f"{rows[-1]['student_env_steps']} student steps", flush=True)
    return [{"config": label, "seed": seed, **{k: row[k] for k in COLUMNS}} for row in rows]


COLUMNS = ("episode", "student_env_steps", "teacher_env_steps", "wall_s", "success_rate",
           "train_success_rate", "goal_coverage", "invalid_goal_fraction")


def steps_to_target(rows: list[dict]) -> float | None:
    """Student steps at the first evaluation at or above the target (None: never reached)."""
    for row in rows:
        if row["success_rate"] >= TARGET:
            return row["student_env_steps"]
    return None


def summarise(rows: list[dict], seeds: list[int]) -> dict:
    summary = {}
    for label in CONFIGS:
        runs = [[r for r in rows if r["config"] == label and r["seed"] == s] for s in seeds]
        reached = [steps_to_target(run) for run in runs]
        summary[label] = {
            "final_success_mean": float(np.mean([run[-1]["success_rate"] for run in runs])),
            "final_success_per_seed": [run[-1]["success_rate"] for run in runs],
            "best_success_mean": float(np.mean([max(r["success_rate"] for r in run) for run in runs])),
            "student_steps_to_90pct_per_seed": reached,
            "seeds_reaching_90pct": sum(r is not None for r in reached),
            "student_steps_final": [run[-1]["student_env_steps"] for run in runs],
            "teacher_steps_final": [run[-1]["teacher_env_steps"] for run in runs],
            "wall_s_per_seed": [round(run[-1]["wall_s"], 1) for run in runs],
        }
    return summary


def plot(rows: list[dict], seeds: list[int], path: Path, budget: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for label in CONFIGS:
        runs = [[r for r in rows if r["config"] == label and r["seed"] == s] for s in seeds]
        for axis, key in zip(axes, ("student_env_steps", "wall_s"), strict=True):
            grid = np.linspace(0, max(run[-1][key] for run in runs), 60)
            curves = np.array([np.interp(grid, [r[key] for r in run], [r["success_rate"] for r in run])
                               for run in runs])
            axis.plot(grid, curves.mean(0), label=label)
            axis.fill_between(grid, curves.min(0), curves.max(0), alpha=0.2)
    for axis, xlabel in zip(axes, ("student environment steps", "wall time (s)"), strict=True):
        axis.axhline(TARGET, color="grey", linestyle=":", linewidth=1)
        axis.set_xlabel(xlabel)
        axis.set_ylabel("success on random goals")
        axis.set_ylim(-0.02, 1.02)
        axis.grid(alpha=0.3)
    axes[0].axvline(budget, color="grey", linestyle="--", linewidth=1)
    axes[0].legend()
    figure.suptitle(f"FetchReach, mean and min-max over {len(seeds)} seeds")
    figure.tight_layout()
    figure.savefig(path, dpi=120)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="write the summary figures to this file")
    parser.add_argument("--out", default="benchmarks/results/learning", help="folder for runs, CSV and PNG")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--jobs", type=int, default=2, help="runs in parallel (one core each)")
    parser.add_argument("--student-steps", type=int, default=20_000, help="student step budget per run")
    parser.add_argument("--eval-every", type=int, default=5, help="episodes between evaluations")
    parser.add_argument("--eval-episodes", type=int, default=30)
    parser.add_argument("--configs", nargs="+", choices=list(CONFIGS), default=list(CONFIGS))
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="config override applied to every run (repeatable)")
    args = parser.parse_args()
    for label in [c for c in CONFIGS if c not in args.configs]:
        del CONFIGS[label]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = list(range(args.seeds))
    jobs = [(label, seed) for seed in seeds for label in CONFIGS]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        results = list(pool.map(run_one, *zip(*jobs, strict=True), [args] * len(jobs)))
    rows = [row for run in results for row in run]
    with (out / "curves.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=["config", "seed", *COLUMNS])
        writer.writeheader()
        writer.writerows(rows)
    plot(rows, seeds, out / "curves.png", args.student_steps)
    summary = summarise(rows, seeds)
    print(f"\nFetchReach, {len(seeds)} seeds, budget {args.student_steps} student steps "
          f"(target: {TARGET:.0%} on random goals)")
    print(f"{'config':15s} {'final success':>14s} {'seeds >= 90%':>13s} {'steps to 90% (per seed)':>26s} "
          f"{'teacher steps':>14s} {'wall s':>8s}")
    for label, s in summary.items():
        reached, teacher = str(s["student_steps_to_90pct_per_seed"]), int(np.mean(s["teacher_steps_final"]))
        print(f"{label:15s} {s['final_success_mean']:14.2f} {s['seeds_reaching_90pct']:>10d}/{len(seeds)} "
              f"{reached:>26s} {teacher:14d} {np.mean(s['wall_s_per_seed']):8.0f}")
    for name, figure in ANCHORS.items():
        print(f"anchor  {name}: {figure}")
    if args.json:
        payload = {"budget_student_steps": args.student_steps, "seeds": seeds, "overrides": args.set,
                   "summary": summary, "anchors": ANCHORS}
        write_json(args.json, payload)
    return 0


if __name__ == "__main__":
    sys.exit(main())
