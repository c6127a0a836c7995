"""``exit_service``: a stopped service exits without the interpreter's teardown, but as the
interpreter would have it: its worker threads' work done, its logs flushed, its exit status kept."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tests.helpers.services import REPO

SERVICE = '''
import logging, queue, sys, threading
from pathlib import Path
from mtasp.sdk.context import exit_service

out = Path(sys.argv[1])
logging.basicConfig(filename=out / "service.log", level=logging.INFO)
jobs = queue.Queue()

def worker():
    job = jobs.get()
    (out / "result").write_text(str(sum(range(job))))

threading.Thread(target=worker).start()
logging.getLogger("service").info("stopped cleanly")
jobs.put(10**6)       # work still queued when main returns
exit_service(7)
'''


def test_a_service_exits_with_its_status_after_its_threads_work_and_its_logs(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-c", SERVICE, str(tmp_path)], cwd=REPO, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 7, done.stderr
    assert (tmp_path / "result").read_text() == str(sum(range(10**6)))
    assert "stopped cleanly" in (tmp_path / "service.log").read_text()


IDLE_POOL = """
import concurrent.futures, sys
from pathlib import Path
from mtasp.sdk import context
from mtasp.sdk.context import exit_service

context.THREAD_JOIN_S = 0.2
pool = concurrent.futures.ThreadPoolExecutor(1)
pool.submit(Path(sys.argv[1], "done").write_text, "yes").result()   # its worker now idles, never shut down
exit_service(5)
"""


def test_an_idle_pool_worker_never_shut_down_does_not_hang_the_exit(tmp_path: Path) -> None:
    """Only the interpreter's exit wakes such a worker: exit_service hands over to it."""
    done = subprocess.run([sys.executable, "-c", IDLE_POOL, str(tmp_path)], cwd=REPO, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 5, done.stderr
    assert (tmp_path / "done").read_text() == "yes"
