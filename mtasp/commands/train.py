"""``mtasp train``: a training run on the embedded Cogment stack (or on services given by endpoint).

The run folder gets ``config.yaml`` first, then, as the run goes: ``metrics.csv``,
``eval.csv``, ``tensorboard/``, ``goals.jsonl``, ``logs/``, ``checkpoint/`` (after every episode,
what ``--resume`` continues from: docs/crash-safety.md); at the end ``plot.png``,
``trainer_stats.json`` and ``launcher_stats.json``.
"""

from __future__ import annotations

import argparse
import json
import secrets
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

from mtasp.atomic import atomic_write
from mtasp.commands.common import add_config_arguments, config_from_args, config_overrides
from mtasp.config.base import from_dict, read_file, to_dict
from mtasp.config.run import RunConfig
from mtasp.errors import UserError
from mtasp.run import lock as run_lock
from mtasp.run.metrics import read_table
from mtasp.run.resume import plan_resume
from mtasp.run.tracking import check_tracker
from mtasp.sdk.requirement import require_cogment
from mtasp.stack.official import AUTO, resolve_cogment
from mtasp.stack.processes import (
    LAUNCHER_STATS_FILE,
    TIMINGS_FILE,
    Stack,
    die_with_parent,
    python_module,
    terminate,
    write_timings,
)
from mtasp.stack.supervisor import LAUNCHER_GRACE_S, SERVICE_LOST, stop_launcher, supervise

ENDPOINT_FLAGS = ("orchestrator", "model_registry", "environment", "actors", "datalog")
SIGTERM_STATUS = 143  # 128 + SIGTERM, as a shell reports a process that SIGTERM ended


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_config_arguments(parser)
    parser.add_argument("--run-dir", type=Path, help="the run folder to write (default: "
                        "runs/PRESET-sSEED-TIME; with --from-goals: FROM-offline)")
    parser.add_argument("--from-goals", type=Path, metavar="RUN_DIR",
                        help="train a fresh student, with no teachers, on the goal dataset of that earlier "
                             "run (docs/interns.md); its config is the default")
    parser.add_argument("--resume", type=Path, metavar="RUN_DIR",
                        help="continue a killed run from its checkpoint, with its own config "
                             "(docs/crash-safety.md)")
    parser.add_argument("--run-id", help="the run's id (default: a new one); must match a remote trainer's")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing run folder")
    parser.add_argument("--track", metavar="TRACKER", help="also send metrics, config and plots to an "
                        "experiment tracker: wandb or mlflow (sets tracking.backend; docs/tracking.md)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--cogment", nargs="?", const=AUTO, metavar="PATH",
                        help="run the orchestrator, model registry (and directory) with the official cogment"
                             " executable at PATH (alone: $COGMENT_BIN, else cogment on PATH)")
    group = parser.add_argument_group("services running elsewhere (default: start them here)")
    for name in ENDPOINT_FLAGS:
        group.add_argument(f"--{name.replace('_', '-')}", metavar="URL", dest=name,
                           help=f"use the {name.replace('_', ' ')} at this grpc://host:port")


def run(args: argparse.Namespace) -> int:
    require_cogment()  # every service needs it: say so here, not in five service logs
    if args.resume is not None:
        run_dir, config, run_id = prepare_resume(args)
        check_tracker_installed(config)
        return execute(run_dir, config, run_id, progress=not args.no_progress, resume=True)
    endpoint_sets = [f"services.{name}={url}" for name in ENDPOINT_FLAGS if (url := getattr(args, name))]
    if args.track is not None:
        endpoint_sets.append(f"tracking.backend={check_tracker(args.track)}")
    if args.cogment:
        endpoint_sets.append(f"services.cogment={resolve_cogment(args.cogment)}")
    if args.from_goals is not None:
        from mtasp.intern.offline import default_run_dir, offline_run_config

        overrides = config_overrides(args, endpoint_sets)
        config = offline_run_config(args.from_goals, args.preset, args.config, overrides)
        args.run_dir = args.run_dir or default_run_dir(args.from_goals)
    else:
        config = config_from_args(args, endpoint_sets)
    args.run_dir = args.run_dir or default_run_dir_for(args, config)
    check_tracker_installed(config)
    if config.curriculum.mode != "teachers" and not config.offline.goals:
        raise UserError("curriculum.mode: the distributed service runs MT-ASP ('teachers'); run the "
                        "no-curriculum baseline in process (mtasp local --baseline no_curriculum)")
    if config.offline.goals:
        from mtasp.intern.offline import load_recorded_goals

        load_recorded_goals(config)  # a bad offline.goals fails here, before anything starts
    run_id = args.run_id or new_run_id()
    prepare_run_dir(args.run_dir, args.overwrite)
    write_run_files(args.run_dir, config, run_id)
    return execute(args.run_dir, config, run_id, progress=not args.no_progress)


class Terminated(KeyboardInterrupt):
    """SIGTERM (``timeout``, systemd, ``docker stop``, CI cancellation): handled as Ctrl-C is."""


def _on_sigterm(signum: int, frame: object) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # the clean stop it starts is not cut short by another
    raise Terminated()


def execute(run_dir: Path, config: RunConfig, run_id: str, progress: bool, resume: bool = False) -> int:
    """Start the services, run the launcher under supervision, stop the services, report."""
    stack = Stack(config, run_dir, run_id, resume=resume)
    started = time.perf_counter()
    code = 1
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        urls = stack.spawn()
        if config.services.discover:  # the launcher finds the services through the directory
            stack.wait_ready()
        code = run_launcher(stack, run_dir, run_id, urls, progress=progress)
    except KeyboardInterrupt as interrupt:
        code = SIGTERM_STATUS if isinstance(interrupt, Terminated) else 130
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # the services' stop is not cut short either
        exits = stack.stop()
        signal.signal(signal.SIGTERM, previous)
    try:
        write_timings(run_dir, stack.timings, _first_trial_at(run_dir))
    except OSError as error:  # e.g. the full disk that stopped the run: a diagnostic fails nothing
        note(f"warning: could not write {TIMINGS_FILE}: {error}")
    failed = {name: status for name, status in exits.items() if status not in (0, -15)}
    report(run_dir, code, time.perf_counter() - started, failed)
    return code


def _first_trial_at(run_dir: Path) -> float:
    """When the launcher started this session's first trial (``launcher_stats.json``); 0: it did not."""
    try:
        return float(json.loads((run_dir / LAUNCHER_STATS_FILE).read_text()).get("first_trial_at", 0.0))
    except (OSError, ValueError):
        return 0.0


def prepare_resume(args: argparse.Namespace) -> tuple[Path, RunConfig, str]:
    """The killed run's folder, config and id, checked against its checkpoint (nothing changed on error)."""
    flags = [("--preset", args.preset), ("--config", args.config), ("--set", args.overrides),
             ("--run-dir", args.run_dir), ("--run-id", args.run_id), ("--from-goals", args.from_goals),
             ("--overwrite", args.overwrite), ("--seed", args.seed), ("--track", args.track),
             ("--cogment", args.cogment)]
    flags += [(f"--{name.replace('_', '-')}", getattr(args, name)) for name in ENDPOINT_FLAGS]
    given = [flag for flag, value in flags if value not in (None, False, [], "")]
    if given:
        raise UserError(f"--resume continues a run with its own config.yaml and services; "
                        f"drop {', '.join(given)}")
    run_dir = args.resume
    run_lock.check_not_running(run_dir, "--resume", note=note)
    for name in ("config.yaml", "run.json"):
        if not (run_dir / name).is_file():
            raise UserError(f"{run_dir / name} is missing: {run_dir} is not a run folder of mtasp train")
    config = from_dict(RunConfig, read_file(run_dir / "config.yaml"))
    try:
        info = json.loads((run_dir / "run.json").read_text())
        run_id = str(info["run_id"])
    except (ValueError, KeyError, TypeError) as error:
        raise UserError(f"{run_dir / 'run.json'} is damaged ({error}); nothing was changed") from None
    point = plan_resume(run_dir, config)
    episodes = config.curriculum.episodes
    final = [row for row in read_table(run_dir, "eval") if int(float(row["episode"])) >= episodes]
    if point.episode >= episodes and final:
        raise UserError(f"{run_dir} has finished ({episodes} episodes and the final evaluation): "
                        "nothing to resume")
    info.setdefault("resumed", []).append({"at": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "command": sys.argv,
                                           "from_episode": point.episode})
    atomic_write(run_dir / "run.json", (json.dumps(info, indent=2) + "\n").encode())
    print(f"mtasp train: resuming {run_dir} after episode {point.episode} of {episodes} "
          f"({len(point.goals)} goals kept)", file=sys.stderr)
    return run_dir, config, run_id


def check_tracker_installed(config: RunConfig) -> None:
    """A config's tracker (file, `--set` or resumed run): its extra is checked before anything starts."""
    if config.tracking.backend != "none":
        check_tracker(config.tracking.backend)


def default_run_dir_for(args: argparse.Namespace, config: RunConfig) -> Path:
    """``runs/<preset>-s<seed>-<time>`` (the config file's name stands in for a preset; else ``default``)."""
    name = args.preset or (Path(args.config).stem if args.config else "default")
    return Path("runs") / f"{name}-s{config.seed}-{time.strftime('%Y%m%d-%H%M%S')}"


def new_run_id() -> str:
    return f"r{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(3)}"


def prepare_run_dir(run_dir: Path, overwrite: bool) -> None:
    """An empty run folder; an existing non-empty one only with ``--overwrite`` (nothing is lost silently).

    A folder that a live trainer holds (:mod:`mtasp.run.lock`) is never removed; a path that
    is a file, or a folder that cannot be made, is a one-line error before anything starts.
    """
    if run_dir.exists() and not run_dir.is_dir():
        raise UserError(f"--run-dir {run_dir}: is a file, not a folder; choose another --run-dir")
    if run_dir.exists() and any(run_dir.iterdir()):
        if not overwrite:
            raise UserError(f"run folder {run_dir} exists and is not empty; choose another --run-dir "
                            "or pass --overwrite to replace it")
        run_lock.check_not_running(run_dir, "--overwrite", note=note)
        shutil.rmtree(run_dir)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe = run_dir / ".writable"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as error:
        raise UserError(f"--run-dir {run_dir}: cannot create or write it ({error.strerror})") from None


def note(message: str) -> None:
    print(f"mtasp train: {message}", file=sys.stderr, flush=True)


def write_run_files(run_dir: Path, config: RunConfig, run_id: str) -> None:
    """The full config (what every service reads) and the run's identity, before anything starts."""
    atomic_write(run_dir / "config.yaml", yaml.safe_dump(to_dict(config), sort_keys=False).encode())
    info = {"run_id": run_id, "command": sys.argv, "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    atomic_write(run_dir / "run.json", (json.dumps(info, indent=2) + "\n").encode())


def run_launcher(stack: Stack, run_dir: Path, run_id: str, urls: dict[str, str], progress: bool) -> int:
    """Run the launcher in the foreground, under supervision; on Ctrl-C let it terminate its trials.

    Services still starting (``stack.ready`` false) are waited for here while the launcher
    starts beside them: its imports (a few tenths of a second) are then not on the start-up's path.
    """
    argv = [*python_module("mtasp.app.orchestrator"), "--run-dir", str(run_dir), "--run-id", run_id,
            *[arg for name in ENDPOINT_FLAGS for arg in (f"--{name.replace('_', '-')}", urls[name])]]
    if not progress:
        argv.append("--no-progress")
    if not stack.ready:
        argv += ["--services-starting", str(stack.config.services.startup_timeout_s)]
    launcher = subprocess.Popen(argv, env=stack.launcher_env(), preexec_fn=die_with_parent)
    try:
        if not stack.ready:
            _wait_for_services(stack, launcher)
        return supervise(stack, launcher, run_dir)
    except KeyboardInterrupt as interrupt:
        # A Ctrl-C reached the launcher too (same process group); a SIGTERM may have reached
        # only us: pass it on (the launcher takes it as one Ctrl-C, however many come).
        if isinstance(interrupt, Terminated) and launcher.poll() is None:
            launcher.send_signal(signal.SIGTERM)
        stop_launcher(launcher, interrupted=True)  # let it clean up, bounded
        raise


def _wait_for_services(stack: Stack, launcher: subprocess.Popen) -> None:
    """:meth:`Stack.wait_ready`; if a service does not get ready, the launcher waiting for it stops too."""
    try:
        stack.wait_ready()
    except UserError:
        # SIGTERM, not the supervisor's SIGINT: a launcher still importing dies quietly of it
        # (a KeyboardInterrupt would print a traceback); one already running takes it as Ctrl-C.
        terminate(launcher, LAUNCHER_GRACE_S, signal.SIGTERM)
        raise


def report(run_dir: Path, code: int, wall_s: float, failed: dict[str, int]) -> None:
    evals = [row for row in read_table(run_dir, "eval") if row.get("success_rate", "") != ""]
    last = f"; success rate on random goals {float(evals[-1]['success_rate']):.2f}" if evals else ""
    status = {0: "finished", 130: "interrupted", SIGTERM_STATUS: "stopped by SIGTERM",
              SERVICE_LOST: "stopped"}.get(code, "failed")
    print(f"mtasp train: {status} in {wall_s:.0f} s{last}; results in {run_dir}/", file=sys.stderr)
    for name, status_code in failed.items():
        print(f"mtasp train: warning: the {name} service exited with status {status_code} "
              f"(see {run_dir}/logs/{name}.log)", file=sys.stderr)
    if code in (130, SIGTERM_STATUS):
        print(f"mtasp train: the run stopped cleanly after its last checkpoint; continue it with: "
              f"mtasp train --resume {run_dir}", file=sys.stderr)
