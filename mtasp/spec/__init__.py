"""The generated Cogment spec of MT-ASP.

``from mtasp.spec import cog_settings, pb`` gives the ``cog_settings`` module the
Cogment SDK needs and the protobuf messages of ``protos/mtasp.proto``.
"""

from mtasp.build_spec import is_stale

if is_stale():
    raise ImportError(
        "The generated Cogment spec in mtasp/spec/generated/ is missing or stale: "
        "run `make spec` (python -m mtasp.build_spec)."
    )

from mtasp.spec.generated import cog_settings  # noqa: E402
from mtasp.spec.generated import mtasp_pb2 as pb  # noqa: E402

__all__ = ["cog_settings", "pb"]
