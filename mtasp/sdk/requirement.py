"""The Cogment SDK, which this package needs but cannot declare: the check and the command that installs it.

``cogment==2.10.1`` is the last SDK release, and its metadata pins Python < 3.11,
grpcio < 1.49 and protobuf < 4. It runs on the versions this package declares (the whole
test suite runs on them), but no resolver can install it as declared, so ``pyproject.toml``
leaves it out and it is installed on its own, without its dependencies
(:data:`INSTALL_COMMAND`; ``make setup`` does it, hash-checked, from
``requirements-cogment.lock``). What the SDK imports (grpcio, grpcio-reflection,
protobuf, prometheus-client, PyYAML, typing-extensions) is declared by this package.

:func:`require_cogment` runs before anything imports ``cogment`` (``mtasp.app``,
``mtasp.embedded``, ``mtasp.spec``; the CLI turns any other failed ``import cogment`` into
the same line), so a missing or different SDK is one
clear line naming the command, not a ``ModuleNotFoundError`` deep in a service.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util

from mtasp.errors import UserError

COGMENT_VERSION = "2.10.1"
INSTALL_COMMAND = f"pip install --no-deps --ignore-requires-python cogment=={COGMENT_VERSION}"


class CogmentMissingError(UserError, ImportError):
    """The Cogment SDK is not installed, or not the version this package was checked with."""


def cogment_problem() -> str | None:
    """What is wrong with the installed Cogment SDK, or None if it is the expected one."""
    if importlib.util.find_spec("cogment") is None:
        return "the Cogment SDK is not installed"
    try:
        version = importlib.metadata.version("cogment")
    except importlib.metadata.PackageNotFoundError:
        return "the Cogment SDK on the path has no package metadata (not installed by pip)"
    if version != COGMENT_VERSION:
        return f"the Cogment SDK is version {version}, this package needs {COGMENT_VERSION}"
    return None


def require_cogment() -> None:
    """Raise :class:`CogmentMissingError` naming the install command unless cogment 2.10.1 is importable."""
    problem = cogment_problem()
    if problem is not None:
        raise CogmentMissingError(f"{problem}; install it without its stale pins: {INSTALL_COMMAND}")


def is_cogment_import_error(error: BaseException) -> bool:
    """Whether ``error`` is an import of ``cogment`` (or one of its modules) that failed."""
    return isinstance(error, ModuleNotFoundError) and (error.name or "").split(".")[0] == "cogment"
