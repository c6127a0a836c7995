"""The model registry's storage: the archive on disk and the in-memory version cache.

:class:`Archive` owns ``--archive_dir`` (layout in the package docstring). Its methods do
blocking file I/O; the registry calls them through ``asyncio.to_thread`` so that a 50 MB
write never stalls other RPCs. Every file is written with :func:`atomic_write` (temporary
file, fsync, ``os.replace``, fsync of the folder), and a version's info file is written after
its data file, so a crash leaves either the whole version or, at worst, stray files that
:meth:`Archive.load` sweeps away.

:class:`VersionCache` is a least-recently-used map of version data, bounded by a number of
items. Published (non-archived) versions live only there; archived ones are cached to save
a disk read. An entry can be pinned (the registry pins each model's latest published
version) so that whatever ``VersionUpdate`` announces can still be fetched.
"""

from __future__ import annotations

import base64
import hashlib
import json
import logging
import os
import shutil
import uuid
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mtasp.atomic import TEMP_SUFFIX as _TEMP_SUFFIX
from mtasp.atomic import atomic_write
from mtasp.atomic import fsync_dir as _fsync_dir
from mtasp.embedded.model_registry.validation import is_valid_model_id

log = logging.getLogger(__name__)

ARCHIVE_FORMAT = 1
MODEL_INFO_FILENAME = "model.json"
_TRASH_PREFIX = ".trash-"


@dataclass(frozen=True)
class ModelInfo:
    """A model: its id and its free-form string properties (``user_data``)."""

    model_id: str
    user_data: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class VersionInfo:
    """One version ("iteration" in the SDK) of a model, without its data."""

    model_id: str
    version_number: int
    creation_timestamp: int  # nanoseconds since the Unix epoch
    archived: bool
    data_hash: str  # standard base64 of the SHA-256 of the data
    data_size: int
    user_data: dict[str, str] = field(default_factory=dict)


@dataclass
class LoadedModel:
    """What :meth:`Archive.load` found for one model."""

    info: ModelInfo
    last_version_number: int
    versions: list[VersionInfo]


class ArchiveError(Exception):
    """The archive folder cannot be used, or one of its files is damaged."""


def compute_data_hash(data: bytes) -> str:
    """The registry's hash of version data: standard base64 of its SHA-256 digest."""
    return base64.b64encode(hashlib.sha256(data).digest()).decode("ascii")


def _dump_json(document: dict[str, Any]) -> bytes:
    return json.dumps(document, indent=1, sort_keys=True).encode("utf-8") + b"\n"


def version_stem(version_number: int) -> str:
    """The archive's file name of a version, without ``.json`` / ``.data``."""
    return f"v{version_number:09d}"


class Archive:
    """The archived models and versions under one folder (see the package docstring)."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    # ----- start-up -----

    def load(self) -> list[LoadedModel]:
        """Create the folder if needed, sweep crash leftovers and read every model's metadata."""
        if self.root.exists() and not self.root.is_dir():
            raise ArchiveError(f"the archive path {self.root} is not a folder")
        try:
            self.root.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise ArchiveError(f"cannot create the archive folder {self.root}: {error}") from error
        if not os.access(self.root, os.W_OK | os.X_OK):
            raise ArchiveError(f"the archive folder {self.root} is not writable")
        models = []
        for entry in sorted(self.root.iterdir()):
            if entry.name.startswith(_TRASH_PREFIX):
                shutil.rmtree(entry, ignore_errors=True)
            elif entry.name.endswith(_TEMP_SUFFIX) and entry.name.startswith("."):
                entry.unlink(missing_ok=True)
            elif entry.is_dir() and is_valid_model_id(entry.name):
                loaded = self._load_model(entry)
                if loaded is not None:
                    models.append(loaded)
            else:
                log.warning("ignoring %s in the archive folder: not a model folder", entry)
        return models

    def _load_model(self, model_dir: Path) -> LoadedModel | None:
        info_path = model_dir / MODEL_INFO_FILENAME
        if not info_path.exists():
            # A crash between creating the folder and writing model.json: nothing was stored.
            log.warning("ignoring %s: it has no %s", model_dir, MODEL_INFO_FILENAME)
            return None
        document = self._read_json(info_path)
        model_id = model_dir.name
        if document.get("model_id") != model_id:
            raise ArchiveError(f"{info_path} names model {document.get('model_id')!r}, not {model_id!r}")
        versions = []
        for entry in sorted(model_dir.iterdir()):
            if entry.name.startswith(".") and entry.name.endswith(_TEMP_SUFFIX):
                entry.unlink(missing_ok=True)
            elif entry.name.startswith("v") and entry.suffix == ".json":
                version = self._load_version(model_id, entry)
                if version is not None:
                    versions.append(version)
        self._sweep_orphan_data(model_dir, {version_stem(v.version_number) for v in versions})
        last = max([int(document.get("last_version_number", 0))] + [v.version_number for v in versions])
        return LoadedModel(ModelInfo(model_id, dict(document.get("user_data", {}))), last, versions)

    def _load_version(self, model_id: str, info_path: Path) -> VersionInfo | None:
        document = self._read_json(info_path)
        try:
            version = VersionInfo(
                model_id=model_id,
                version_number=int(document["version_number"]),
                creation_timestamp=int(document["creation_timestamp"]),
                archived=True,
                data_hash=str(document["data_hash"]),
                data_size=int(document["data_size"]),
                user_data={str(k): str(v) for k, v in document.get("user_data", {}).items()},
            )
        except (KeyError, TypeError, ValueError) as error:
            raise ArchiveError(f"{info_path} is not a version info file: {error!r}") from error
        data_path = info_path.with_suffix(".data")
        if not data_path.exists() or data_path.stat().st_size != version.data_size:
            log.error("skipping %s: its data file %s is missing or has the wrong size", info_path, data_path)
            return None
        return version

    @staticmethod
    def _sweep_orphan_data(model_dir: Path, kept_stems: set[str]) -> None:
        # Data is written before its info file: data without info is an interrupted write.
        for data_path in model_dir.glob("v*.data"):
            if data_path.stem not in kept_stems:
                log.warning("removing %s: an interrupted archive write", data_path)
                data_path.unlink(missing_ok=True)

    @staticmethod
    def _read_json(path: Path) -> dict[str, Any]:
        try:
            document = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as error:
            raise ArchiveError(f"cannot read {path}: {error}") from error
        if not isinstance(document, dict) or document.get("format") != ARCHIVE_FORMAT:
            raise ArchiveError(f"{path} is not a model registry file of format {ARCHIVE_FORMAT}")
        return document

    # ----- writes -----

    def save_model(self, info: ModelInfo, last_version_number: int, durable: bool = True) -> None:
        """Create or rewrite a model's ``model.json`` (its properties and version counter)."""
        model_dir = self.root / info.model_id
        if not model_dir.exists():
            model_dir.mkdir()
            _fsync_dir(self.root)
        document = {
            "format": ARCHIVE_FORMAT,
            "model_id": info.model_id,
            "user_data": dict(info.user_data),
            "last_version_number": last_version_number,
        }
        atomic_write(model_dir / MODEL_INFO_FILENAME, _dump_json(document), durable=durable)

    def save_version(self, info: VersionInfo, data: bytes) -> None:
        """Store an archived version: its data first, then its info file, which commits it."""
        model_dir = self.root / info.model_id
        stem = version_stem(info.version_number)
        atomic_write(model_dir / f"{stem}.data", data)
        document = {
            "format": ARCHIVE_FORMAT,
            "model_id": info.model_id,
            "version_number": info.version_number,
            "creation_timestamp": info.creation_timestamp,
            "data_hash": info.data_hash,
            "data_size": info.data_size,
            "user_data": dict(info.user_data),
        }
        atomic_write(model_dir / f"{stem}.json", _dump_json(document))

    def read_version_data(self, info: VersionInfo) -> bytes:
        """Read an archived version's data, checking it against its recorded size and hash."""
        path = self.root / info.model_id / f"{version_stem(info.version_number)}.data"
        data = path.read_bytes()
        if len(data) != info.data_size or compute_data_hash(data) != info.data_hash:
            raise ArchiveError(f"{path} is damaged: its size or hash no longer matches its info file")
        return data

    def delete_version(self, info: VersionInfo) -> None:
        """Remove an archived version: its info file first (a crash leaves orphan data, swept at load)."""
        stem = self.root / info.model_id / version_stem(info.version_number)
        Path(f"{stem}.json").unlink(missing_ok=True)
        Path(f"{stem}.data").unlink(missing_ok=True)

    def delete_model(self, model_id: str) -> None:
        """Remove a model's folder; a rename first makes the removal atomic."""
        model_dir = self.root / model_id
        if not model_dir.exists():
            return
        trash = self.root / f"{_TRASH_PREFIX}{model_id}-{uuid.uuid4().hex[:8]}"
        os.replace(model_dir, trash)
        _fsync_dir(self.root)
        shutil.rmtree(trash, ignore_errors=True)


CacheKey = tuple[str, int]  # (model id, version number)


class VersionCache:
    """Version data, least recently used first out, bounded to ``max_items`` unpinned entries
    and ``max_bytes`` bytes in all (0: no bound on bytes).

    Pinned entries are never evicted (they still count towards both bounds, so the cache
    can exceed them by the pinned entries). ``on_evict(key)`` is called for every evicted
    entry, so the owner can forget versions that only lived here.
    """

    def __init__(self, max_items: int, on_evict: Callable[[CacheKey], None] | None = None,
                 max_bytes: int = 0) -> None:
        if max_items < 1:
            raise ValueError(f"the version cache needs room for at least 1 item, not {max_items}")
        if max_bytes < 0:
            raise ValueError(f"the version cache's byte bound must be >= 0, not {max_bytes}")
        self.max_items = max_items
        self.max_bytes = max_bytes
        self.bytes = 0
        self._entries: OrderedDict[CacheKey, bytes] = OrderedDict()
        self._pinned: set[CacheKey] = set()
        self._on_evict = on_evict

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, key: object) -> bool:
        return key in self._entries

    def keys(self) -> Iterator[CacheKey]:
        """The keys, least recently used first."""
        return iter(list(self._entries))

    def get(self, key: CacheKey) -> bytes | None:
        """The data for ``key`` (marking it as recently used), or None."""
        data = self._entries.get(key)
        if data is not None:
            self._entries.move_to_end(key)
        return data

    def put(self, key: CacheKey, data: bytes, pinned: bool = False) -> None:
        """Insert or refresh an entry, then evict unpinned entries beyond the bounds."""
        self.bytes += len(data) - len(self._entries.get(key, b""))
        self._entries[key] = data
        self._entries.move_to_end(key)
        if pinned:
            self._pinned.add(key)
        self._evict()

    def unpin(self, key: CacheKey) -> None:
        """Make ``key`` evictable again (a no-op if it was not pinned) and enforce the bound."""
        if key in self._pinned:
            self._pinned.discard(key)
            self._evict()

    def remove_model(self, model_id: str) -> None:
        """Drop every entry of a model, without calling ``on_evict``."""
        for key in [key for key in self._entries if key[0] == model_id]:
            self.bytes -= len(self._entries.pop(key))
            self._pinned.discard(key)

    def remove(self, key: CacheKey) -> None:
        """Drop one entry (a pruned version), without calling ``on_evict``."""
        if key in self._entries:
            self.bytes -= len(self._entries.pop(key))
        self._pinned.discard(key)

    def _evict(self) -> None:
        for key in [key for key in self._entries if key not in self._pinned]:
            over_items = len(self._entries) > self.max_items
            over_bytes = self.max_bytes > 0 and self.bytes > self.max_bytes
            if not (over_items or over_bytes):
                return
            self.bytes -= len(self._entries.pop(key))
            if self._on_evict is not None:
                self._on_evict(key)
