"""The Cogment spec of MT-ASP: its generator (:mod:`mtasp.spec.build`) and what it generates.

``from mtasp.spec import cog_settings, pb`` gives the ``cog_settings`` module the
Cogment SDK needs and the protobuf messages of ``protos/mtasp.proto``. They load on first
use, after a staleness check (in a development checkout only: an installed wheel ships the
generated files without their sources), so that the generator itself
(``python -m mtasp.spec.build``) imports even when the generated files are missing or stale.
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    # What the type checker sees: the generated modules and their protoc stubs (``.pyi``).
    from mtasp.spec.generated import cog_settings
    from mtasp.spec.generated import mtasp_pb2 as pb

_GENERATED = {"cog_settings": "mtasp.spec.generated.cog_settings", "pb": "mtasp.spec.generated.mtasp_pb2"}

__all__ = ["cog_settings", "pb"]


def __getattr__(name: str) -> ModuleType:
    if name not in _GENERATED:
        raise AttributeError(f"module 'mtasp.spec' has no attribute {name!r}")
    from mtasp.spec.build import is_stale

    if is_stale():
        raise ImportError(
            "The generated Cogment spec in mtasp/spec/generated/ is missing or stale: "
            "run `make spec` (python -m mtasp.spec.build)."
        )
    from mtasp.sdk.requirement import require_cogment

    require_cogment()  # cog_settings imports cogment: name the install command if it is missing
    module = importlib.import_module(_GENERATED[name])
    globals()[name] = module
    return module
