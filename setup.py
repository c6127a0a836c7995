"""The distribution's packages, and the Cogment spec built into it; the rest is in ``pyproject.toml``.

The Cogment app's services keep the design card's top-level folders (``environment/``,
``actors/``, ``trainer/``, ``orchestrator/``) and install inside ``mtasp.app``, so that no
installed top-level name collides with another distribution on PyPI (``trainer``, ...):
``tests/packaging/test_wheel.py`` checks the wheel's top-level names against
``tests/packaging/pypi_taken_names.txt``.

The generated spec (``mtasp/spec/generated/``, never committed) ships inside the wheel: a
build from a checkout (re)generates it first when it is missing or stale, so a wheel never
carries a spec older than ``cogment.yaml`` and ``protos/``.
"""

import sys
from pathlib import Path

from setuptools import find_packages, setup

sys.path.insert(0, str(Path(__file__).resolve().parent))  # this checkout's mtasp.spec.build
from mtasp.spec import build as spec_build

APP_FOLDERS = ("environment", "actors", "trainer", "orchestrator")

if spec_build.in_checkout() and spec_build.is_stale():
    spec_build.generate()

setup(
    packages=sorted({*find_packages(include=["mtasp", "mtasp.*"]), "mtasp.spec.generated"})
    + [f"mtasp.app.{folder}" for folder in APP_FOLDERS],
    package_dir={f"mtasp.app.{folder}": folder for folder in APP_FOLDERS},
)
