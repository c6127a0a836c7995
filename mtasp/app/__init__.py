"""The Cogment app: the services this project defines, kept in the repository's top-level folders.

``environment/``, ``actors/``, ``trainer/`` and ``orchestrator/`` (the orchestrator *client*, which
launches trials) install as ``mtasp.app.environment`` and so on (``package-dir`` in
``pyproject.toml``), so that no installed top-level name collides with another distribution.
Run each with ``python -m mtasp.app.NAME``. The Cogment services themselves (the orchestrator
server, the model registry) are stood in for by :mod:`mtasp.embedded`.
"""

from mtasp.sdk.requirement import require_cogment

require_cogment()  # every module below imports cogment: one clear line if it is missing
