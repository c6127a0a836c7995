"""The trials and their samples, in memory or in a file that survives a restart.

Semantics follow the official backends (``backend/memory/memory.go``, ``backend/bolt``):

- trials are listed in the order they were first added; a listing position is the paging
  handle, and a deleted trial keeps its position (so handles stay valid) but is never listed;
- a trial's ``last_state`` is the state of its newest sample, and its samples end with the
  first ENDED one: a reader of a live trial gets each sample as it arrives until then;
- the memory store holds at most ``max_samples_size`` bytes of (serialized) samples and, past
  that, drops the samples of the least recently used *ended* trials (their info stays).

The file store appends every change to one file, each record ``kind (1 byte) + length
(uint32 little-endian) + protobuf bytes``: ``T`` a ``StoredTrialInfo`` (trial id, user id,
params), ``S`` a ``StoredTrialSample``, ``D`` a ``DeleteTrialsRequest``. At start the file is
replayed; a record cut short by a crash is dropped (with a warning) and the file truncated
there. Samples stay on disk (the store keeps their offsets). Nothing is pickled.
"""

from __future__ import annotations

import asyncio
import logging
import os
import struct
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from cogment.api import common_pb2, trial_datastore_pb2

log = logging.getLogger("mtasp.trial_datastore")

DEFAULT_MAX_SAMPLES_SIZE = 1024 * 1024 * 1024  # the official 1 GiB
FILE_MAGIC = b"MTASP-TRIAL-DATASTORE-1\n"
_HEADER = struct.Struct("<cI")
ENDED = common_pb2.ENDED


class UnknownTrialError(KeyError):
    def __init__(self, trial_id: str) -> None:
        super().__init__(trial_id)
        self.trial_id = trial_id

    def __str__(self) -> str:
        return f'no trial "{self.trial_id}" found'  # the official message


@dataclass
class StoredTrial:
    trial_id: str
    user_id: str
    params: common_pb2.TrialParams
    state: int = common_pb2.UNKNOWN
    samples_count: int = 0
    samples: list = field(default_factory=list)  # bytes (memory) or (offset, length) (file)
    size: int = 0
    ended: bool = False
    evicted: bool = False

    def info(self) -> trial_datastore_pb2.StoredTrialInfo:
        return trial_datastore_pb2.StoredTrialInfo(
            trial_id=self.trial_id,
            last_state=self.state,
            user_id=self.user_id,
            samples_count=self.samples_count,
            params=self.params,
        )


class RecordFile:
    """The file store's append-only record file."""

    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        if os.fstat(self._fd).st_size == 0:
            os.write(self._fd, FILE_MAGIC)

    def records(self) -> Iterator[tuple[bytes, int, bytes]]:
        """Every complete record as (kind, offset of its bytes, its bytes); truncates a cut-short tail."""
        with open(self.path, "rb") as file:
            if file.read(len(FILE_MAGIC)) != FILE_MAGIC:
                raise ValueError(f"{self.path} is not a trial datastore file (bad header)")
            offset = len(FILE_MAGIC)
            while header := file.read(_HEADER.size):
                kind, length = _HEADER.unpack(header) if len(header) == _HEADER.size else (b"?", -1)
                data = file.read(length) if length >= 0 else b""
                if length < 0 or len(data) != length:
                    log.warning(
                        "%s: dropping a record cut short at byte %d (a crash while writing)",
                        self.path,
                        offset,
                    )
                    os.ftruncate(self._fd, offset)
                    return
                yield kind, offset + _HEADER.size, data
                offset += _HEADER.size + length

    def append(self, kind: bytes, data: bytes) -> tuple[int, int]:
        offset = os.lseek(self._fd, 0, os.SEEK_END)
        os.write(self._fd, _HEADER.pack(kind, len(data)) + data)  # unbuffered: a crash loses nothing written
        return offset + _HEADER.size, len(data)

    def read(self, offset: int, length: int) -> bytes:
        return os.pread(self._fd, length, offset)

    def close(self) -> None:
        os.fsync(self._fd)
        os.close(self._fd)


class TrialStore:
    """The datastore's trials; ``file`` set: the file store, else the memory store."""

    def __init__(
        self, max_samples_size: int = DEFAULT_MAX_SAMPLES_SIZE, file: RecordFile | None = None
    ) -> None:
        self.max_samples_size = max_samples_size
        self.file = file
        self.order: list[str | None] = []  # trial ids by first addition; None where deleted
        self.trials: OrderedDict[str, StoredTrial] = OrderedDict()  # least recently used first
        self.samples_size = 0
        self.changed = asyncio.Event()  # set, then replaced, at each change: await the one you hold
        if file is not None:
            self._replay(file)

    # -- changes
    def add_trial(self, trial_id: str, user_id: str, params: common_pb2.TrialParams) -> None:
        self._apply_trial(trial_id, user_id, params)
        if self.file is not None:
            info = trial_datastore_pb2.StoredTrialInfo(trial_id=trial_id, user_id=user_id, params=params)
            self.file.append(b"T", info.SerializeToString())
        self._notify()

    def add_samples(self, samples: list[trial_datastore_pb2.StoredTrialSample]) -> None:
        for sample in samples:
            if sample.trial_id not in self.trials:
                raise UnknownTrialError(sample.trial_id)
        for sample in samples:
            data = sample.SerializeToString()
            handle = self.file.append(b"S", data) if self.file is not None else data
            self._apply_sample(sample, handle, len(data))
        self._evict()
        self._notify()

    def delete(self, trial_ids: list[str]) -> None:
        self._apply_delete(trial_ids)
        if self.file is not None:
            self.file.append(
                b"D", trial_datastore_pb2.DeleteTrialsRequest(trial_ids=trial_ids).SerializeToString()
            )
        self._notify()

    def _apply_trial(self, trial_id: str, user_id: str, params: common_pb2.TrialParams) -> None:
        trial = self.trials.get(trial_id)
        if trial is None:
            self.trials[trial_id] = StoredTrial(trial_id, user_id, params)
            self.order.append(trial_id)
        else:
            trial.user_id, trial.params = user_id, params
            self.trials.move_to_end(trial_id)

    def _apply_sample(self, sample: trial_datastore_pb2.StoredTrialSample, handle: bytes | tuple[int, int],
                      size: int) -> None:
        trial = self.trials[sample.trial_id]
        trial.samples.append(handle)
        trial.samples_count += 1
        trial.state = sample.state
        trial.ended = trial.ended or sample.state == ENDED
        if self.file is None:
            trial.size += size
            self.samples_size += size

    def _apply_delete(self, trial_ids: list[str]) -> None:
        for trial_id in trial_ids:
            trial = self.trials.pop(trial_id, None)
            if trial is not None:
                self.samples_size -= trial.size
                self.order[self.order.index(trial_id)] = None

    def _replay(self, file: RecordFile) -> None:
        for kind, offset, data in file.records():
            if kind == b"T":
                info = trial_datastore_pb2.StoredTrialInfo.FromString(data)
                self._apply_trial(info.trial_id, info.user_id, info.params)
            elif kind == b"S":
                sample = trial_datastore_pb2.StoredTrialSample.FromString(data)
                if sample.trial_id in self.trials:
                    self._apply_sample(sample, (offset, len(data)), len(data))
            elif kind == b"D":
                self._apply_delete(list(trial_datastore_pb2.DeleteTrialsRequest.FromString(data).trial_ids))
            else:
                raise ValueError(f"{file.path}: unknown record kind {kind!r} at byte {offset}")
        log.info("loaded %d trials from %s", len(self.trials), file.path)

    def _evict(self) -> None:
        for trial in list(self.trials.values()):
            if self.file is not None or self.samples_size <= self.max_samples_size:
                return
            if trial.ended and trial.samples:
                self.samples_size -= trial.size
                trial.samples, trial.size, trial.evicted = [], 0, True
                log.debug("evicted the samples of trial %s (memory bound)", trial.trial_id)

    def _notify(self) -> None:
        self.changed.set()
        self.changed = asyncio.Event()

    # -- queries
    def get(self, trial_id: str) -> StoredTrial:
        trial = self.trials.get(trial_id)
        if trial is None:
            raise UnknownTrialError(trial_id)
        self.trials.move_to_end(trial_id)
        return trial

    def sample(self, trial: StoredTrial, index: int) -> bytes:
        handle = trial.samples[index]
        if isinstance(handle, bytes):
            return handle
        assert self.file is not None  # only the file store keeps (offset, length) handles
        return self.file.read(*handle)

    def select(
        self, ids: list[str], properties: dict[str, str], start: int, count: int
    ) -> tuple[list[StoredTrial], int]:
        """Up to ``count`` (0: all) matching trials from listing position ``start``, and the next position."""
        wanted = set(ids)
        found: list[StoredTrial] = []
        next_position = 0
        for position in range(max(start, 0), len(self.order)):
            if count > 0 and len(found) >= count:
                break
            trial_id = self.order[position]
            if trial_id is None or (wanted and trial_id not in wanted):
                continue
            trial = self.trials[trial_id]
            if all(trial.params.properties.get(key) == value for key, value in properties.items()):
                found.append(trial)
                next_position = position + 1
        return found, next_position

    def close(self) -> None:
        if self.file is not None:
            self.file.close()
