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
