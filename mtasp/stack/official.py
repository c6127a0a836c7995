"""``mtasp train --cogment [PATH]``: the official ``cogment`` executable for the Cogment services.

With it, ``mtasp train`` runs ``PATH services orchestrator|model_registry|directory ...`` (the
official command lines, without our ``--mtasp_extensions``: the official semantics) instead of
the embedded ``mtasp services ...``, and its own services (environment, actors, trainer,
launcher) for the rest. ``--cogment`` alone takes ``$COGMENT_BIN``, else ``cogment`` on PATH.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from mtasp.errors import UserError

AUTO = "auto"  # --cogment with no PATH


def resolve_cogment(value: str) -> str:
    """The absolute path of the executable ``value`` names (``auto``: COGMENT_BIN, else PATH)."""
    if value == AUTO:
        found = os.environ.get("COGMENT_BIN") or shutil.which("cogment")
        if not found:
            raise UserError("--cogment: COGMENT_BIN is not set and there is no `cogment` on PATH; give the"
                            " executable's path (--cogment /path/to/cogment)")
        value = found
    path = Path(value).expanduser()
    if not path.is_file() or not os.access(path, os.X_OK):
        raise UserError(f"--cogment: {value} is not an executable file")
    return str(path.resolve())


def official_services(cogment: str) -> list[str]:
    """The argv prefix of an official service: ``cogment services``."""
    return [cogment, "services"]
