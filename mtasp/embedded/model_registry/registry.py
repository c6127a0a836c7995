"""The model registry's state and rules, independent of gRPC.

:class:`ModelRegistry` holds every model and its live versions in memory, and delegates
persistence to an :class:`~mtasp.embedded.model_registry.storage.Archive` and version data to
a :class:`~mtasp.embedded.model_registry.storage.VersionCache`. All its methods run on one
asyncio event loop; blocking file I/O goes to worker threads. Mutations of one model are
serialised by a per-model lock, so version numbers are assigned in order and a deletion
never races a write into the same folder.

Version numbers are 1-based and never reused for a model, even across restarts (the last
number handed out is kept in ``model.json``). A negative number ``-k`` means ``latest - (k-1)``,
where ``latest`` is the highest version still retrievable.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field

from mtasp.embedded.model_registry.storage import (
    Archive,
    ArchiveError,
    CacheKey,
    ModelInfo,
    VersionCache,
    VersionInfo,
)
from mtasp.embedded.model_registry.validation import InvalidModelIdError, validate_model_id

log = logging.getLogger(__name__)


class RegistryError(Exception):
    """Base of the errors that the gRPC layer turns into a status code."""


class UnknownModelError(RegistryError):
    """The model does not exist (or was deleted)."""


class UnknownVersionError(RegistryError):
    """The model exists but not that version (never created, or evicted from the cache)."""


class InvalidRequestError(RegistryError):
    """The request itself is malformed: a bad model id, handle, size or hash."""


class DamagedArchiveError(RegistryError):
    """An archived version's file no longer matches its recorded size or hash."""


class RegistryClosedError(RegistryError):
    """The registry is shutting down."""


# Where this registry may differ from the official one (--mtasp_extensions; all on by default here,
# off in `mtasp services model_registry` unless named): docs/model-registry-notes.md.
EXTENSIONS: dict[str, str] = {
    "never_reuse_versions": "version numbers are never handed out twice (official: the next number follows"
                            " the latest version left, so those of lost published versions come back)",
    "pin_latest": "each model's latest published version stays in the cache (official: plain LRU, it can be"
                  " evicted between its announcement and its fetch)",
}


@dataclass
class _Model:
    """One model's in-memory state. ``versions`` is kept sorted by version number."""

    info: ModelInfo
    last_version_number: int
    versions: dict[int, VersionInfo] = field(default_factory=dict)
    changed: asyncio.Event = field(default_factory=asyncio.Event)
    deleted: bool = False

    def latest(self) -> VersionInfo | None:
        return self.versions[next(reversed(self.versions))] if self.versions else None

    def resolve(self, version_number: int) -> VersionInfo:
        """The live version ``version_number`` designates (negative: counted from the latest)."""
        wanted = version_number
        if version_number < 0:
            latest = self.latest()
            wanted = (latest.version_number if latest else 0) + version_number + 1
        info = self.versions.get(wanted)
        if info is None:
            raise UnknownVersionError(
                f"model {self.info.model_id!r} has no version {version_number}"
                + (f" (resolved to {wanted})" if wanted != version_number else "")
                + (f"; its versions go from {next(iter(self.versions))} to {next(reversed(self.versions))}"
                   if self.versions else "; it has no version yet")
            )
        return info

    def notify(self) -> None:
        """Wake every watcher; each then re-reads the state."""
        self.changed.set()
        self.changed = asyncio.Event()


@dataclass(frozen=True)
class Retention:
    """Which archived versions of a model the archive keeps: the last ``keep_last`` and every
    ``keep_every``-th (by version number); ``keep_last`` 0 keeps everything (the default)."""

    keep_last: int = 0
    keep_every: int = 0

    def dropped(self, numbers: list[int]) -> list[int]:
        """The version numbers of ``numbers`` (archived, any order) that are not kept."""
        if self.keep_last <= 0:
            return []
        ordered = sorted(set(numbers))
        last = set(ordered[-self.keep_last:])
        return [n for n in ordered
                if n not in last and not (self.keep_every > 0 and n % self.keep_every == 0)]

    def __str__(self) -> str:
        every = f" and every {self.keep_every}th" if self.keep_every else ""
        return f"keeping the last {self.keep_last}{every}" if self.keep_last else "keeping everything"


class ModelRegistry:
    """Models, their versions and the rules of the Cogment model registry v2 API."""

    def __init__(self, archive: Archive, cache_max_items: int = 100, cache_max_bytes: int = 0,
                 retention: Retention | None = None,
                 extensions: frozenset[str] = frozenset(EXTENSIONS)) -> None:
        self._archive = archive
        self.extensions = extensions  # names from EXTENSIONS; none: the official registry's rules
        self._cache = VersionCache(cache_max_items, on_evict=self._forget_evicted,
                                   max_bytes=cache_max_bytes)
        self.retention = retention or Retention()
        self._models: dict[str, _Model] = {}
        self._locks: dict[str, asyncio.Lock] = {}
        self._closed = False

    async def open(self) -> None:
        """Load the archive (raises :class:`~mtasp.embedded.model_registry.storage.ArchiveError`)."""
        loaded = await asyncio.to_thread(self._archive.load)
        for model in loaded:
            versions = {v.version_number: v for v in sorted(model.versions, key=lambda v: v.version_number)}
            self._models[model.info.model_id] = _Model(model.info, model.last_version_number, versions)
        log.info("loaded %d models and %d archived versions from %s",
                 len(loaded), sum(len(m.versions) for m in loaded), self._archive.root)

    def close(self) -> None:
        """Refuse new watchers and end the current ones (they get :class:`RegistryClosedError`)."""
        self._closed = True
        for model in self._models.values():
            model.notify()

    # ----- models -----

    async def create_or_update_model(self, info: ModelInfo) -> None:
        """Create a model, or replace the properties of an existing one."""
        validate_id(info.model_id)
        async with self._lock(info.model_id):
            model = self._models.get(info.model_id)
            last = model.last_version_number if model else 0
            await asyncio.to_thread(self._archive.save_model, info, last)
            if model is None:
                self._models[info.model_id] = _Model(info, last)
            else:
                model.info = info

    async def delete_model(self, model_id: str) -> None:
        """Delete a model and all its versions; its watchers get :class:`UnknownModelError`."""
        async with self._lock(model_id):
            model = self._model(model_id)
            await asyncio.to_thread(self._archive.delete_model, model_id)
            del self._models[model_id]
            self._cache.remove_model(model_id)
            model.deleted = True
            model.notify()

    def get_model(self, model_id: str) -> ModelInfo:
        return self._model(model_id).info

    def list_models(self, offset: int = 0, count: int = 0) -> list[ModelInfo]:
        """Models ordered by id, from ``offset``, at most ``count`` of them (0: all)."""
        ids = sorted(self._models)[offset:]
        if count > 0:
            ids = ids[:count]
        return [self._models[model_id].info for model_id in ids]

    # ----- versions -----

    async def create_version(self, model_id: str, data: bytes, data_hash: str, archived: bool,
                             user_data: dict[str, str] | None = None,
                             creation_timestamp: int = 0) -> VersionInfo:
        """Add the next version of a model; ``data_hash`` must be :func:`compute_data_hash` of ``data``."""
        async with self._lock(model_id):
            model = self._model(model_id)
            info = VersionInfo(
                model_id=model_id,
                version_number=self._next_number(model),
                creation_timestamp=creation_timestamp or time.time_ns(),
                archived=archived,
                data_hash=data_hash,
                data_size=len(data),
                user_data=dict(user_data or {}),
            )
            if archived:
                await asyncio.to_thread(self._archive.save_version, info, data)
                await self._prune(model, info.version_number)
            else:
                # Only the counter is written, and not fsynced: a crash of this process keeps it,
                # so published-only numbers are not handed out twice.
                await asyncio.to_thread(self._archive.save_model, model.info, info.version_number, False)
            self._add_version(model, info, data)
        return info

    def _next_number(self, model: _Model) -> int:
        if "never_reuse_versions" in self.extensions:
            return model.last_version_number + 1
        latest = model.latest()  # official: after the latest version left, so lost numbers come back
        return (latest.version_number if latest else 0) + 1

    def _add_version(self, model: _Model, info: VersionInfo, data: bytes) -> None:
        previous = model.latest()
        model.last_version_number = info.version_number
        model.versions[info.version_number] = info
        # The latest published version is pinned (extension pin_latest): it is what
        # VersionUpdate announces, and it must still be there when the watcher fetches it.
        pin = "pin_latest" in self.extensions
        self._cache.put((info.model_id, info.version_number), data, pinned=pin and not info.archived)
        if previous is not None and pin:
            self._cache.unpin((previous.model_id, previous.version_number))
        model.notify()

    async def _prune(self, model: _Model, newest: int) -> None:
        """Remove the archived versions :attr:`retention` does not keep (the newest always stays)."""
        archived = [number for number, info in model.versions.items() if info.archived] + [newest]
        doomed = [model.versions[number] for number in self.retention.dropped(archived)]
        for info in doomed:
            await asyncio.to_thread(self._archive.delete_version, info)
            del model.versions[info.version_number]
            self._cache.remove((info.model_id, info.version_number))
        if doomed:
            log.info("pruned %d archived versions of %r (%s)", len(doomed), model.info.model_id,
                     self.retention)

    def version_info(self, model_id: str, version_number: int) -> VersionInfo:
        """The info of one version (negative numbers count from the latest)."""
        return self._model(model_id).resolve(version_number)

    def list_versions(self, model_id: str, first: int = 1, count: int = 0) -> list[VersionInfo]:
        """Live versions numbered ``first`` or more, in order, at most ``count`` of them (0: all)."""
        model = self._model(model_id)
        infos = [info for number, info in model.versions.items() if number >= first]
        return infos[:count] if count > 0 else infos

    async def version_data(self, model_id: str, version_number: int) -> bytes:
        """The data of one version, from the cache or, for archived versions, from disk."""
        info = self.version_info(model_id, version_number)
        key = (model_id, info.version_number)
        data = self._cache.get(key)
        if data is not None:
            return data
        if not info.archived:
            raise UnknownVersionError(f"version {info.version_number} of model {model_id!r} was evicted")
        try:
            data = await asyncio.to_thread(self._archive.read_version_data, info)
        except FileNotFoundError as error:
            raise UnknownVersionError(f"version {info.version_number} of model {model_id!r} is gone"
                                      ) from error
        except ArchiveError as error:
            raise DamagedArchiveError(str(error)) from error
        model = self._models.get(model_id)
        if model is not None and info.version_number in model.versions:  # not deleted meanwhile
            self._cache.put(key, data)
        return data

    async def watch_latest(self, model_id: str) -> AsyncIterator[VersionInfo]:
        """The current latest version at once (if any), then each newer one; never ends by itself."""
        model = self._model(model_id)
        last_sent = 0
        while True:
            if model.deleted:
                raise UnknownModelError(f"model {model_id!r} was deleted")
            if self._closed:
                raise RegistryClosedError("the model registry is shutting down")
            changed = model.changed
            latest = model.latest()
            if latest is not None and latest.version_number > last_sent:
                last_sent = latest.version_number
                yield latest
                continue  # the consumer may have been slow: look again before sleeping
            await changed.wait()

    # ----- helpers -----

    def _model(self, model_id: str) -> _Model:
        validate_id(model_id)
        model = self._models.get(model_id)
        if model is None:
            raise UnknownModelError(f"no model {model_id!r} in the registry")
        return model

    def _lock(self, model_id: str) -> asyncio.Lock:
        # Kept after a deletion, so that a re-creation waits for the deletion to finish.
        return self._locks.setdefault(model_id, asyncio.Lock())

    def _forget_evicted(self, key: CacheKey) -> None:
        model_id, version_number = key
        model = self._models.get(model_id)
        if model is None:
            return
        info = model.versions.get(version_number)
        if info is not None and not info.archived:
            del model.versions[version_number]
            log.debug("published version %d of model %r evicted from the cache", version_number, model_id)


def validate_id(model_id: str) -> None:
    """Raise :class:`InvalidRequestError` for a model id that the registry refuses."""
    try:
        validate_model_id(model_id)
    except InvalidModelIdError as error:
        raise InvalidRequestError(str(error)) from error
