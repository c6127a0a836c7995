"""Validation of model ids.

A model id names a folder of the archive (``<archive_dir>/<model_id>/``), so it must never
escape that folder or collide with the registry's own bookkeeping entries (which start
with a dot). The accepted alphabet is deliberately small: ASCII letters, digits, ``_``,
``-`` and ``.``, starting with a letter or a digit, at most :data:`MAX_MODEL_ID_LENGTH`
characters. That rules out ``..``, ``/``, ``\\``, absolute paths, empty ids, whitespace and
control characters, and stays portable to any file system.
"""

from __future__ import annotations

import re

MAX_MODEL_ID_LENGTH = 128

_MODEL_ID_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]*")


class InvalidModelIdError(ValueError):
    """A model id that the registry refuses; the message says why."""


def validate_model_id(model_id: str) -> str:
    """Return ``model_id`` unchanged if it is acceptable, else raise :class:`InvalidModelIdError`."""
    if not model_id:
        raise InvalidModelIdError("the model id is empty")
    if len(model_id) > MAX_MODEL_ID_LENGTH:
        raise InvalidModelIdError(
            f"the model id {model_id[:32]!r}... is {len(model_id)} characters long,"
            f" more than the {MAX_MODEL_ID_LENGTH} allowed"
        )
    if _MODEL_ID_PATTERN.fullmatch(model_id) is None:
        raise InvalidModelIdError(
            f"the model id {model_id!r} is not allowed: use ASCII letters, digits, '_', '-' and '.',"
            " starting with a letter or a digit (no '/', no '..', no spaces)"
        )
    return model_id


def is_valid_model_id(model_id: str) -> bool:
    """Whether :func:`validate_model_id` accepts ``model_id``."""
    try:
        validate_model_id(model_id)
    except InvalidModelIdError:
        return False
    return True
