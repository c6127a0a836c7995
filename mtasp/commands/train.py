"""``mtasp train``: a training run on the embedded Cogment stack (or on services given by endpoint).

The run folder gets ``config.yaml`` first, then, as the run goes: ``metrics.csv``,
``eval.csv``, ``tensorboard/``, ``goals.jsonl``, ``logs/``; at the end ``checkpoint/``
(safetensors weights), ``plot.png``, ``trainer_stats.json`` and ``launcher_stats.json``.
"""

from __future__ import annotations

import argparse
import json
import secrets
import shutil
import subprocess
import sys
import time
from pathlib import Path

import yaml

from mtasp.commands.common import add_config_arguments, config_from_args
from mtasp.config.base import to_dict
from mtasp.config.run import RunConfig
from mtasp.errors import UserError
from mtasp.metrics import read_table
from mtasp.services.model_registry.storage import atomic_write
from mtasp.stack import Stack

ENDPOINT_FLAGS = ("orchestrator", "model_registry", "environment", "actors", "datalog")
LAUNCHER_GRACE_S = 30.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    parser.add_argument("--run-dir", required=True, type=Path, help="the run folder to write")
    parser.add_argument("--run-id", help="the run's id (default: a new one); must match a remote trainer's")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing run folder")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    group = parser.add_argument_group("services running elsewhere (default: start them here)")
    for name in ENDPOINT_FLAGS:
        group.add_argument(f"--{name.replace('_', '-')}", metavar="URL", dest=name,
                           help=f"use the {name.replace('_', ' ')} at this grpc://host:port")


def run(args: argparse.Namespace) -> int:
    endpoint_sets = [f"services.{name}={url}" for name in ENDPOINT_FLAGS if (url := getattr(args, name))]
    config = config_from_args(args, endpoint_sets)
    if config.curriculum.mode != "teachers":
        raise UserError("curriculum.mode: the distributed service runs MT-ASP ('teachers'); run the "
                        "no-curriculum baseline in-process (mtasp.algorithm, --baseline no_curriculum)")
    run_id = args.run_id or new_run_id()
    prepare_run_dir(args.run_dir, args.overwrite)
    write_run_files(args.run_dir, config, run_id)
    stack = Stack(config, args.run_dir, run_id)
    started = time.perf_counter()
    code = 1
    try:
        urls = stack.start()
        code = run_launcher(args.run_dir, run_id, urls, progress=not args.no_progress)
    except KeyboardInterrupt:
        code = 130
    finally:
        exits = stack.stop()
    failed = {name: status for name, status in exits.items() if status not in (0, -15)}
    report(args.run_dir, code, time.perf_counter() - started, failed)
    return code


def new_run_id() -> str:
    return f"r{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(3)}"


def prepare_run_dir(run_dir: Path, overwrite: bool) -> None:
    """An empty run folder; an existing non-empty one only with ``--overwrite`` (nothing is lost silently)."""
    if run_dir.exists() and any(run_dir.iterdir()):
        if not overwrite:
            raise UserError(f"run folder {run_dir} exists and is not empty; choose another --run-dir "
                            "or pass --overwrite to replace it")
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)


def write_run_files(run_dir: Path, config: RunConfig, run_id: str) -> None:
    """The full config (what every service reads) and the run's identity, before anything starts."""
    atomic_write(run_dir / "config.yaml", yaml.safe_dump(to_dict(config), sort_keys=False).encode())
    info = {"run_id": run_id, "command": sys.argv, "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    atomic_write(run_dir / "run.json", (json.dumps(info, indent=2) + "\n").encode())


def run_launcher(run_dir: Path, run_id: str, urls: dict[str, str], progress: bool) -> int:
    """Run the launcher in the foreground; on Ctrl-C let it terminate its trials (bounded)."""
    argv = [sys.executable, "-m", "orchestrator", "--run-dir", str(run_dir), "--run-id", run_id,
            *[arg for name in ENDPOINT_FLAGS for arg in (f"--{name.replace('_', '-')}", urls[name])]]
    if not progress:
        argv.append("--no-progress")
    launcher = subprocess.Popen(argv)
    try:
        return launcher.wait()
    except KeyboardInterrupt:
        # The launcher got the same SIGINT (same process group): give it time to clean up.
        try:
            launcher.wait(LAUNCHER_GRACE_S)
        except subprocess.TimeoutExpired:
            launcher.kill()
            launcher.wait()
        raise


def report(run_dir: Path, code: int, wall_s: float, failed: dict[str, int]) -> None:
    evals = [row for row in read_table(run_dir, "eval") if row.get("success_rate", "") != ""]
    last = f"; success rate on random goals {float(evals[-1]['success_rate']):.2f}" if evals else ""
    status = {0: "finished", 130: "interrupted"}.get(code, "failed")
    print(f"mtasp train: {status} in {wall_s:.0f} s{last}; results in {run_dir}/", file=sys.stderr)
    for name, status_code in failed.items():
        print(f"mtasp train: warning: the {name} service exited with status {status_code} "
              f"(see {run_dir}/logs/{name}.log)", file=sys.stderr)
