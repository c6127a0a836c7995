"""What a live intern's slot costs a training trial: no slot, a slot nobody joins, an intern attached.

Three real ``mtasp train`` runs with the same config (the full stack as processes on
127.0.0.1), timed by the launcher per trial (``launcher_stats.json``: ``trial_s`` summed
start-to-end seconds per mode, ``+intern`` for trials that carried the slot):

* ``none``: no intern, no slot (the default);
* ``empty_slot``: a lease that never expires and no intern, so every training trial carries
  the optional slot and waits ``launcher.intern_join_timeout_s`` for a join that never comes
  (the worst case: what trials pay in the lease's last ``ttl_s`` after a kill -9);
* ``attached``: ``mtasp intern --run`` attached as soon as the run's services answer; only the
  trials it was offered are counted.

    .venv/bin/python benchmarks/intern_delay.py --json intern_delay.json [--episodes 10]

Reports the mean training-trial time of each, and the ratios to ``none``.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from common import write_json  # noqa: E402

from mtasp.intern.lease import intern_attached, write_lease  # noqa: E402

POLL_S = 0.05


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="fetch-reach-quick")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    parser.add_argument("--timeout", type=float, default=600.0, help="per run, seconds")
    parser.add_argument("--json", type=Path, metavar="FILE", help="write the results here")
    return parser.parse_args(argv)


def wait_for(condition, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out waiting for {what}")
        time.sleep(POLL_S)


def run_id_of(run_dir: Path) -> str | None:
    try:
        return json.loads((run_dir / "run.json").read_text())["run_id"]
    except (OSError, ValueError, KeyError):
        return None


def attach_intern(run_dir: Path, run_id: str, train: subprocess.Popen) -> subprocess.Popen:
    """Start ``mtasp intern`` as soon as the run takes one (again while the trainer is not up yet)."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and train.poll() is None:
        wait_for(lambda: (run_dir / "services.json").exists(), 120, "services.json")
        intern = subprocess.Popen([sys.executable, "-m", "mtasp", "intern", "--run", str(run_dir),
                                   "--log-level", "warning"], cwd=REPO, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)
        wait_for(lambda process=intern: intern_attached(run_dir, run_id) or process.poll() is not None, 120,
                 "the lease")
        if intern.poll() is None:
            return intern
    raise RuntimeError("the intern could not attach to the run")


def one_run(case: str, run_dir: Path, args: argparse.Namespace) -> dict:
    argv = [sys.executable, "-m", "mtasp", "train", "--preset", args.preset, "--run-dir", str(run_dir),
            "--no-progress", "--set", f"curriculum.episodes={args.episodes}",
            *[a for kv in args.overrides for a in ("--set", kv)]]
    train = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    intern = None
    try:
        if case != "none":
            wait_for(lambda: run_id_of(run_dir) or train.poll() is not None, 120, "run.json")
            run_id = run_id_of(run_dir)
            if case == "empty_slot":
                write_lease(run_dir, run_id, ttl_s=1e9)
            else:
                intern = attach_intern(run_dir, run_id, train)
        _, stderr = train.communicate(timeout=args.timeout)
        if train.returncode != 0:
            raise RuntimeError(f"{case}: mtasp train failed:\n{stderr[-2000:]}")
    finally:
        for process in (train, intern):
            if process is not None and process.poll() is None:
                process.kill()
                process.wait()
    stats = json.loads((run_dir / "launcher_stats.json").read_text())
    slots, trials = stats["intern_slots"], stats["by_mode"]["train"]
    key, count = ("train+intern", slots) if case != "none" else ("train", trials)
    if count == 0:
        raise RuntimeError(f"{case}: no training trial carried the intern's slot")
    return {"case": case, "train_trials": trials, "trials_with_slot": slots,
            "mean_trial_s": stats["trial_s"][key] / count, "launcher_wall_s": stats["wall_s"]}


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    results = {}
    with tempfile.TemporaryDirectory(prefix="intern-delay-") as tmp:
        for case in ("none", "empty_slot", "attached"):
            results[case] = one_run(case, Path(tmp) / case, args)
            print(f"{case:>10}: {results[case]['mean_trial_s'] * 1000:8.1f} ms per training trial "
                  f"({results[case]['trials_with_slot']} of {results[case]['train_trials']} with the slot)")
    base = results["none"]["mean_trial_s"]
    ratios = {case: results[case]["mean_trial_s"] / base for case in ("empty_slot", "attached")}
    print(f"ratios to no slot: empty slot {ratios['empty_slot']:.2f}x, "
          f"intern attached {ratios['attached']:.2f}x")
    report = {"preset": args.preset, "episodes": args.episodes, "overrides": args.overrides,
              "machine": platform.platform(), "results": results, "ratio_to_no_slot": ratios}
    write_json(args.json, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
