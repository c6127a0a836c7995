"""The goal dataset: every goal a teacher set, with the start state it set it from.

One JSON object per line (``goals.jsonl``), appended as the trainer learns of each goal:

``{"episode": 3, "teacher": 1, "trial": "...", "task": "fetch-reach", "valid": true,
"reason": "", "student_success": false, "goal": [x, y, z], "start_state": "<base64>"}``

The goal is float32 written exactly (a float32 printed as the shortest float64 that reads
back to it), and ``start_state`` is the task's :class:`~mtasp.tasks.base.StartState` bytes,
so an offline trial restores s0 bit for bit and sets the same goal.

Crash safety: the file is only ever appended to, one whole line per ``write`` followed by
``flush`` and ``fsync``. A crash can leave at most a torn last line (no newline); the
reader ignores it and :class:`GoalDatasetWriter` cuts it off before appending, so every
complete record survives and no half record is ever read.

A finished dataset may also be kept as ``goals.jsonl.gz`` (:func:`archive_goal_dataset`: a grid
commits the goals its offline cells train on beside their source's results); every reader takes
either.
"""

from __future__ import annotations

import base64
import gzip
import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mtasp.atomic import atomic_write, cut_torn_tail, with_path
from mtasp.errors import UserError
from mtasp.tasks.base import StartState

FILE_NAME = "goals.jsonl"
ARCHIVE_NAME = "goals.jsonl.gz"


@dataclass(frozen=True)
class GoalRecord:
    """One teacher goal (or, with ``teacher`` = -1, any recorded goal)."""

    episode: int
    teacher: int
    trial: str
    start_state: StartState
    goal: np.ndarray
    valid: bool
    reason: str = ""
    student_success: bool = False

    def to_json(self) -> str:
        return json.dumps({
            "episode": self.episode, "teacher": self.teacher, "trial": self.trial,
            "task": self.start_state.task, "valid": self.valid, "reason": self.reason,
            "student_success": self.student_success,
            "goal": [float(value) for value in np.asarray(self.goal, dtype=np.float32)],
            "start_state": base64.b64encode(self.start_state.data).decode("ascii"),
        }, separators=(",", ":"))

    @classmethod
    def from_json(cls, line: str) -> GoalRecord:
        data = json.loads(line)
        return cls(
            episode=int(data["episode"]), teacher=int(data["teacher"]), trial=str(data["trial"]),
            start_state=StartState(data["task"], base64.b64decode(data["start_state"])),
            goal=np.asarray(data["goal"], dtype=np.float32), valid=bool(data["valid"]),
            reason=str(data["reason"]), student_success=bool(data["student_success"]),
        )


class GoalDatasetWriter:
    """Appends :class:`GoalRecord` lines durably; reopening resumes after the last whole record."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        cut_torn_tail(self.path)  # a torn last line from a crash: drop it
        self._file = open(self.path, "ab")  # noqa: SIM115 - kept open for appends, closed in close()

    def append(self, records: Iterable[GoalRecord]) -> int:
        """Write ``records`` (one ``write`` each) and make them durable; return how many."""
        count = 0
        try:
            for record in records:
                self._file.write(record.to_json().encode("utf-8") + b"\n")
                count += 1
            if count:
                self._file.flush()
                os.fsync(self._file.fileno())
        except OSError as error:
            raise with_path(error, self.path) from error
        return count

    def size(self) -> int:
        """Bytes written so far (every one a whole record): what a checkpoint records."""
        return self._file.tell()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> GoalDatasetWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def dataset_in(folder: Path) -> Path | None:
    """The goal dataset a folder holds: ``goals.jsonl`` (a run), else ``goals.jsonl.gz`` (an archive)."""
    for name in (FILE_NAME, ARCHIVE_NAME):
        if (Path(folder) / name).is_file():
            return Path(folder) / name
    return None


def archive_goal_dataset(source: Path, archive: Path) -> None:
    """Write the finished dataset ``source`` gzipped to ``archive``, the same bytes for the same goals
    (no timestamp in the gzip header), so a recommitted archive is no change."""
    atomic_write(archive, gzip.compress(Path(source).read_bytes(), compresslevel=9, mtime=0))


def read_goal_dataset(path: str | Path) -> list[GoalRecord]:
    """Every complete record of a goal dataset (a file, gzipped or not, or a folder holding one).

    A torn last line is skipped; a corrupt line elsewhere raises :class:`UserError` naming it.
    """
    path = Path(path)
    if path.is_dir():
        path = dataset_in(path) or path / FILE_NAME
    if not path.is_file():
        raise UserError(f"no goal dataset at {path}")
    try:
        data = path.read_bytes()
        if path.name.endswith(".gz"):
            data = gzip.decompress(data)
        lines = data[:data.rfind(b"\n") + 1].decode("utf-8").splitlines()
    except (OSError, EOFError, UnicodeDecodeError) as error:  # gzip.BadGzipFile is an OSError
        raise UserError(f"{path}: cannot read it as a goal dataset ({error})") from None
    records = []
    for number, line in enumerate(lines, start=1):
        try:
            records.append(GoalRecord.from_json(line))
        except (ValueError, KeyError, TypeError) as error:
            raise UserError(f"{path}:{number}: not a goal record ({error})") from None
    return records
