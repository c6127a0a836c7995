"""Crash-safe file writes, shared by every part of a run that writes files.

* :func:`atomic_write`: replace one file whole (temporary file, fsync, ``os.replace``,
  fsync of the folder): a reader, or a process restarted after a crash, sees the old
  file or the new one, never a part of it.
* :func:`replace_directory`: the same for a folder written under a temporary name (the
  run's checkpoint): the previous folder is kept until the new one is complete.
* :func:`cut_torn_tail`: an append-only log (one record per line) reopened after a crash
  loses its torn last line, never a complete one.

Temporary files are named ``.NAME.<random>.tmp`` next to their target, so a folder's
owner can sweep what a crash left behind (the model registry does at start-up).
"""

from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path

TEMP_SUFFIX = ".tmp"


def fsync_dir(path: Path) -> None:
    """Make the entries of folder ``path`` (creations, renames) durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_file(path: Path) -> None:
    """Make the data of file ``path`` durable."""
    with open(path, "rb+") as file:
        os.fsync(file.fileno())


def atomic_write(path: Path, data: bytes, durable: bool = True) -> None:
    """Replace ``path`` with ``data`` so that readers see the old or the new file, never a part.

    With ``durable`` the data and the rename are fsynced, so they also survive a power loss;
    without it they survive a crash of this process (the page cache outlives it) only.
    """
    path = Path(path)
    temp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}{TEMP_SUFFIX}")
    try:
        with open(temp, "wb") as file:
            file.write(data)
            if durable:
                file.flush()
                os.fsync(file.fileno())
        os.replace(temp, path)
    except OSError as error:
        temp.unlink(missing_ok=True)
        raise with_path(error, path) from error
    except BaseException:
        temp.unlink(missing_ok=True)
        raise
    if durable:
        fsync_dir(path.parent)


def with_path(error: OSError, path: Path) -> OSError:
    """``error`` naming ``path`` (a failed ``write`` or ``fsync`` names no file, only "No space left")."""
    if error.filename is not None:
        return error
    return type(error)(error.errno, error.strerror, str(path))


def staging_dir(final: Path) -> Path:
    """The temporary name a new version of folder ``final`` is written under (emptied first)."""
    staging = final.with_name(f".{final.name}{TEMP_SUFFIX}")
    shutil.rmtree(staging, ignore_errors=True)
    return staging


def previous_dir(final: Path) -> Path:
    """Where :func:`replace_directory` keeps the previous ``final`` while it swaps the new one in."""
    return final.with_name(f".{final.name}.old")


def recover_directory(final: Path) -> None:
    """Undo a crash between the two renames of :func:`replace_directory` (the old folder returns)."""
    old = previous_dir(final)
    if not final.exists() and old.is_dir():
        os.replace(old, final)
        fsync_dir(final.parent)


def replace_directory(staging: Path, final: Path) -> None:
    """Swap the complete folder ``staging`` in as ``final``.

    Every file under ``staging`` is fsynced first. The previous ``final`` is renamed aside,
    ``staging`` renamed in, and only then the previous one removed: at every instant one
    complete folder exists (``final``, or ``.final.old`` that :func:`recover_directory`
    puts back).
    """
    for path in sorted(staging.rglob("*")):
        if path.is_file():
            fsync_file(path)
        else:
            fsync_dir(path)
    fsync_dir(staging)
    recover_directory(final)
    old = previous_dir(final)
    shutil.rmtree(old, ignore_errors=True)
    if final.exists():
        os.replace(final, old)
    os.replace(staging, final)
    fsync_dir(final.parent)
    shutil.rmtree(old, ignore_errors=True)


def complete_length(path: Path) -> int:
    """Bytes of ``path`` up to and including its last newline (0 for a missing file)."""
    if not path.exists():
        return 0
    data = path.read_bytes()
    return data.rfind(b"\n") + 1


def cut_torn_tail(path: Path) -> int:
    """Cut a line-per-record log after its last complete line; the length kept."""
    keep = complete_length(path)
    if path.exists() and path.stat().st_size != keep:
        truncate_durably(path, keep)
    return keep


def truncate_durably(path: Path, length: int) -> None:
    """Cut ``path`` to ``length`` bytes and make it durable."""
    with open(path, "rb+") as file:
        file.truncate(length)
        file.flush()
        os.fsync(file.fileno())
