"""The status file as launch scripts use it: a named pipe read one character at a time.

The Cogment SDK's test harness makes the status file a FIFO, reads it a character at a time
and starts the next step on ``R``; a writer that closed after ``I`` would give it end-of-file
instead. A status write must never hold up shutdown (issue 15, defect 6): not with a pipe
whose reader has gone, nor with one that nobody ever opened.
"""

from __future__ import annotations

import os
import queue
import signal
import threading
from pathlib import Path

import pytest

from mtasp.embedded.status_file import StatusFile
from tests.helpers.services import VENV_BIN, ServiceProcess, free_port, port_open

READ_TIMEOUT_S = 30.0
EXIT_TIMEOUT_S = 20.0


class FifoReader:
    """Reads a named pipe one character at a time in a thread; ``""`` marks end-of-file."""

    def __init__(self, path: Path, stop_after: str | None = None) -> None:
        self.path = path
        self.stop_after = stop_after  # close the pipe after reading this character
        self.chars: queue.SimpleQueue[str] = queue.SimpleQueue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        with open(self.path) as pipe:  # blocks until the writer opens it
            while char := pipe.read(1):
                self.chars.put(char)
                if char == self.stop_after:
                    break
        self.chars.put("")

    def next(self) -> str:
        return self.chars.get(timeout=READ_TIMEOUT_S)


def start(log_dir: Path, name: str, status_file: Path) -> tuple[ServiceProcess, int]:
    port = free_port()
    argv = [str(VENV_BIN / "mtasp"), "services", "orchestrator", f"--lifecycle_port={port}",
            f"--actor_port={port}", f"--status_file={status_file}"]
    return ServiceProcess(name, argv, log_dir), port


def test_named_pipe_read_one_char_at_a_time_gets_i_r_t_then_eof(tmp_path):
    fifo = tmp_path / "status"
    os.mkfifo(fifo)
    process, port = start(tmp_path, "orchestrator-fifo", fifo)
    try:
        reader = FifoReader(fifo)
        assert reader.next() == "I"
        assert reader.next() == "R"  # the pipe stayed open after I
        assert port_open(port)  # R means serving
        process.signal(signal.SIGTERM)
        assert reader.next() == "T"
        assert reader.next() == ""  # end-of-file only once the orchestrator is done
        assert process.wait_exit(EXIT_TIMEOUT_S) == 0
    finally:
        process.stop()


def test_sigterm_exits_when_the_pipe_reader_has_gone(tmp_path):
    fifo = tmp_path / "status"
    os.mkfifo(fifo)
    process, _ = start(tmp_path, "orchestrator-fifo-gone", fifo)
    try:
        reader = FifoReader(fifo, stop_after="R")
        assert (reader.next(), reader.next(), reader.next()) == ("I", "R", "")  # the reader left
        process.signal(signal.SIGTERM)
        assert process.wait_exit(EXIT_TIMEOUT_S) == 0  # writing T must not hang the shutdown
        assert "its reader has gone" in process.log_text()
    finally:
        process.stop()


def test_sigterm_exits_when_nobody_ever_opened_the_pipe(tmp_path):
    fifo = tmp_path / "status"
    os.mkfifo(fifo)
    process, port = start(tmp_path, "orchestrator-fifo-unread", fifo)
    try:
        process.wait_ready(lambda: port_open(port))  # serving although nobody reads its statuses
        process.signal(signal.SIGTERM)
        assert process.wait_exit(EXIT_TIMEOUT_S) == 0
        assert "nobody opened it for reading" in process.log_text()
    finally:
        process.stop()


def test_regular_file_is_appended_to_and_kept_across_restarts(tmp_path):
    status_file = tmp_path / "status"
    for run in range(2):
        process, _ = start(tmp_path, f"orchestrator-file-{run}", status_file)
        try:
            process.wait_ready(lambda: status_file.exists() and status_file.read_text().endswith("R"))
            process.signal(signal.SIGTERM)
            assert process.wait_exit(EXIT_TIMEOUT_S) == 0
        finally:
            process.stop()
    assert status_file.read_text() == "IRTIRT"


def test_status_file_refuses_unknown_statuses_and_empty_path_writes_nothing(tmp_path):
    status = StatusFile("")
    status.write("I")
    assert status.close()
    status = StatusFile(str(tmp_path / "s"))
    with pytest.raises(ValueError, match="not one of I, R, T"):
        status.write("X")
    status.write("R")
    assert status.close()
    assert (tmp_path / "s").read_text() == "R"
