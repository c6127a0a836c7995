"""The goal dataset: exact records, append-only, and a torn last line is never read nor kept."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mtasp.errors import UserError
from mtasp.run.goal_dataset import GoalDatasetWriter, GoalRecord, archive_goal_dataset, read_goal_dataset
from mtasp.tasks.base import StartState


def record(i: int) -> GoalRecord:
    goal = np.array([1.0 / 3.0 + i, np.pi, -1e-7], dtype=np.float32)
    start = StartState("fetch-reach", bytes([i, 0, 255]))
    return GoalRecord(episode=i, teacher=i % 2, trial=f"t{i}", start_state=start, goal=goal, valid=i % 3 != 0,
                      reason="" if i % 3 else "off the table", student_success=i == 1)


def test_records_round_trip_exactly(tmp_path: Path):
    with GoalDatasetWriter(tmp_path / "goals.jsonl") as writer:
        assert writer.append([record(0), record(1)]) == 2
    read = read_goal_dataset(tmp_path)
    assert len(read) == 2
    for got, want in zip(read, [record(0), record(1)], strict=True):
        assert got.goal.dtype == np.float32
        assert got.goal.tobytes() == want.goal.tobytes()
        assert (got.start_state, got.episode, got.teacher, got.valid, got.reason, got.student_success) == (
            want.start_state, want.episode, want.teacher, want.valid, want.reason, want.student_success)


def test_a_torn_last_line_is_skipped_and_cut_before_appending(tmp_path: Path):
    path = tmp_path / "goals.jsonl"
    with GoalDatasetWriter(path) as writer:
        writer.append([record(0), record(1)])
    whole = path.read_bytes()
    path.write_bytes(whole + record(2).to_json().encode()[:25])  # a crash in the middle of a write
    assert [r.trial for r in read_goal_dataset(path)] == ["t0", "t1"]
    with GoalDatasetWriter(path) as writer:  # a resumed run
        writer.append([record(3)])
    assert [r.trial for r in read_goal_dataset(path)] == ["t0", "t1", "t3"]
    assert path.read_bytes().startswith(whole)


def test_a_corrupt_line_in_the_middle_is_named(tmp_path: Path):
    path = tmp_path / "goals.jsonl"
    path.write_text(record(0).to_json() + "\n{not json\n" + record(1).to_json() + "\n")
    with pytest.raises(UserError, match=r"goals.jsonl:2: not a goal record"):
        read_goal_dataset(path)


def test_an_archived_dataset_reads_as_the_dataset_and_is_the_same_bytes_each_time(tmp_path: Path):
    run, results = tmp_path / "run", tmp_path / "results"
    run.mkdir()
    results.mkdir()
    with GoalDatasetWriter(run / "goals.jsonl") as writer:
        writer.append([record(i) for i in range(4)])
    archive_goal_dataset(run / "goals.jsonl", results / "goals.jsonl.gz")
    first = (results / "goals.jsonl.gz").read_bytes()
    assert len(first) < (run / "goals.jsonl").stat().st_size
    archived, original = read_goal_dataset(results), read_goal_dataset(run)  # a folder finds either file
    assert [r.to_json() for r in archived] == [r.to_json() for r in original]
    archive_goal_dataset(run / "goals.jsonl", results / "goals.jsonl.gz")
    assert (results / "goals.jsonl.gz").read_bytes() == first  # no timestamp: recommitting changes nothing


def test_a_damaged_archive_is_named(tmp_path: Path):
    path = tmp_path / "goals.jsonl.gz"
    path.write_bytes(b"not gzip at all")
    with pytest.raises(UserError, match=r"goals.jsonl.gz: cannot read it as a goal dataset"):
        read_goal_dataset(path)
