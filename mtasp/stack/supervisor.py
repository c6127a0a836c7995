"""``mtasp train``'s watch over the services it started while the launcher runs.

* A dead **environment** or **actor** service is started again on the same port (at most
  ``services.restarts`` times each). The trials it took down end with the orchestrator's
  hard-end reason; the trainer reports them and the launcher retries them
  (``launcher.trial_retries``), so the run carries on by itself.
* A dead **trainer**, **model registry** or **orchestrator** (or an environment / actor
  service out of restarts) stops the run: the launcher is interrupted (it terminates its
  trials) and ``mtasp train`` exits with status 3, saying how to continue the run with
  ``mtasp train --resume RUN_DIR`` (docs/crash-safety.md).
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

from mtasp.errors import UserError
from mtasp.stack.processes import ServiceProcess, Stack, terminate

RESTARTABLE = ("environment", "actors")
SERVICE_LOST = 3            # mtasp train's exit status when a service is gone for good
POLL_S = 0.5                # the longest a dead service goes unnoticed
LAUNCHER_GRACE_S = 30.0     # how long an interrupted launcher may take to terminate its trials


def note(message: str) -> None:
    print(f"mtasp train: {message}", file=sys.stderr, flush=True)


def supervise(stack: Stack, launcher: subprocess.Popen, run_dir: Path) -> int:
    """Wait for ``launcher``'s exit status, restarting dead environment / actor services meanwhile.

    Returns :data:`SERVICE_LOST` (after stopping the launcher) when a service cannot be
    brought back.
    """
    while True:
        try:
            return launcher.wait(POLL_S)
        except subprocess.TimeoutExpired:
            pass
        for service in stack.dead():
            if not _bring_back(stack, service, run_dir):
                stop_launcher(launcher)
                return SERVICE_LOST


def _bring_back(stack: Stack, service: ServiceProcess, run_dir: Path) -> bool:
    """Restart ``service`` if it may be; whether the run can go on."""
    status = service.process.returncode
    limit = stack.config.services.restarts
    if service.name not in RESTARTABLE or service.restarts >= limit:
        why = (f"it was restarted {service.restarts} times (services.restarts = {limit})"
               if service.name in RESTARTABLE else "its state cannot be rebuilt in mid-run")
        said = service.last_words() or last_error(service)
        hint = "" if "--resume" in said else f" Continue it with: mtasp train --resume {run_dir}"
        note(f"error: the {service.name} service died (status {status}; log {service.log_path}) and {why}"
             f"{f'; it said: {said}' if said else ''}; the run stops.{hint}")
        return False
    note(f"warning: the {service.name} service died (status {status}); restarting it on {service.url} "
         f"(restart {service.restarts + 1} of {limit})")
    try:
        fresh = stack.restart(service)
    except UserError as error:
        note(f"error: could not restart the {service.name} service: {error}. "
             f"Continue the run with: mtasp train --resume {run_dir}")
        return False
    note(f"the {fresh.name} service is back (pid {fresh.process.pid}); the launcher retries its lost trials")
    return True


def last_error(service: ServiceProcess) -> str:
    """The last line of ``service``'s log that reports an error (the cause of its death, if it said)."""
    lines = [line for line in service.log_tail(40).splitlines() if "error" in line.lower()]
    return lines[-1].strip() if lines else ""


def stop_launcher(launcher: subprocess.Popen, interrupted: bool = False) -> None:
    """Interrupt the launcher (it terminates its trials and writes its stats), bounded: then kill it.

    ``interrupted``: it already got the SIGINT (a Ctrl-C reaches its process group too).
    """
    terminate(launcher, LAUNCHER_GRACE_S, signal.SIGINT, signalled=interrupted)
