"""``mtasp intern --run RUN_DIR``: attach a live intern to a running training run (docs/interns.md).

The intern is a Cogment client actor: it joins the run's training trials, attempts the
teachers' goals from s0 (never seeing their actions), learns in this process, and writes
``RUN_DIR/intern/`` (eval.csv next to the student's success rate, plot.png, stats.json,
checkpoint/). It stops when the run ends; Ctrl-C or SIGTERM detaches it at any time, its
results written, without disturbing the run (nor does a SIGKILL). Endpoints default to the
run's ``services.json``.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from pathlib import Path

from mtasp.config.run import valid_endpoint
from mtasp.errors import UserError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", required=True, type=Path, metavar="RUN_DIR",
                        help="the folder of a running mtasp train run")
    parser.add_argument("--orchestrator", metavar="URL",
                        help="the run's orchestrator, grpc://host:port (default: from RUN_DIR/services.json)")
    parser.add_argument("--model-registry", metavar="URL", dest="model_registry",
                        help="the run's model registry, grpc://host:port (default: from services.json)")
    parser.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])


def run(args: argparse.Namespace) -> int:
    from mtasp.intern.live import InternRun, LiveIntern
    from mtasp.sdk.context import configure_logging
    from mtasp.stack.processes import stop_on_sigint_or_sigterm

    for flag, url in (("--orchestrator", args.orchestrator), ("--model-registry", args.model_registry)):
        if url is not None and not valid_endpoint(url):
            raise UserError(f"{flag}: expected an endpoint like grpc://127.0.0.1:9000, got {url!r}")
    configure_logging(args.log_level)
    stop_on_sigint_or_sigterm()  # Compose detaches it with SIGINT, a plain kill with SIGTERM
    intern_run = InternRun.open(args.run, args.orchestrator, args.model_registry)
    intern = LiveIntern(intern_run)
    try:
        stats = asyncio.run(intern.run_until_done())
    except KeyboardInterrupt:
        print(f"mtasp intern: detached; results in {intern_run.out_dir}/", file=sys.stderr)
        return 130
    print(f"mtasp intern: the run ended; {stats.trials_played} attempts, {stats.updates} updates, "
          f"{stats.evaluations} evaluations; results in {intern_run.out_dir}/", file=sys.stderr)
    return 0
