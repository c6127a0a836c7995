"""The official launch protocol's status file: ``I``, ``R`` and ``T`` written to one stream.

Launch scripts, the Cogment SDK's own test harness among them, often make the status file a
named pipe (``os.mkfifo``) and read it one character at a time; they start the next step when
they read ``R``. So the file is opened once and kept open for the life of the process (a
reader that saw the writer close would read end-of-file after ``I``), and each character is
written unbuffered, so the reader gets it at once.

A status write must never hold up the service, above all at shutdown:

- opening a named pipe blocks until someone opens it for reading, so the file is opened and
  written by a daemon thread, never by the event loop or the shutdown path;
- a pipe whose reader has gone fails the write with ``EPIPE``; the writer logs that once and
  drops the rest;
- :meth:`StatusFile.close` waits a bounded time for the pending characters, then gives up on
  them (a pipe that nobody opened keeps the thread blocked in ``open``; it is a daemon thread,
  so the process still exits).
"""

from __future__ import annotations

import logging
import os
import queue
import threading

log = logging.getLogger("mtasp.status_file")

# How long close() waits for the pending characters to be written before giving up on them.
CLOSE_TIMEOUT_S = 1.0
_CLOSE = ""  # queue sentinel: no status character is empty


class StatusFile:
    """Writes status characters to ``path`` (none when ``path`` is empty) from a daemon thread."""

    def __init__(self, path: str) -> None:
        self.path = path
        self._pending: queue.SimpleQueue[str] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        if path:
            self._thread = threading.Thread(target=self._write_all, name="status-file", daemon=True)
            self._thread.start()

    def write(self, status: str) -> None:
        """Queue one status character; returns at once."""
        if status not in ("I", "R", "T"):
            raise ValueError(f"status {status!r} is not one of I, R, T")
        if self._thread is not None:
            self._pending.put(status)

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> bool:
        """Write what is pending (waiting at most ``timeout_s``) and close; True if all got out."""
        if self._thread is None:
            return True
        self._pending.put(_CLOSE)
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.warning("status file %s: nobody opened it for reading within %.1f s; its last"
                        " statuses are dropped", self.path, timeout_s)
            return False
        return True

    def _write_all(self) -> None:
        try:
            # O_APPEND: a regular file that a launcher reuses keeps its earlier statuses, as with
            # the official orchestrator; on a named pipe this open waits for a reader.
            descriptor = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        except OSError as error:
            log.error("status file %s cannot be opened: %s", self.path, error)
            return
        try:
            while (status := self._pending.get()) != _CLOSE:
                if not self._write_one(descriptor, status):
                    return
        finally:
            os.close(descriptor)

    def _write_one(self, descriptor: int, status: str) -> bool:
        try:
            os.write(descriptor, status.encode())  # unbuffered: the reader gets it now
            return True
        except BrokenPipeError:
            log.warning("status file %s: its reader has gone; status %s and later ones are dropped",
                        self.path, status)
        except OSError as error:
            log.error("status file %s: writing %s failed: %s", self.path, status, error)
        return False
