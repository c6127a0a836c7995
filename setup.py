"""Which packages the distribution holds; everything else is in ``pyproject.toml``.

The Cogment app's services keep the design card's top-level folders (``environment/``,
``actors/``, ``trainer/``, ``orchestrator/``) and install inside ``mtasp.app``, so that no
installed top-level name collides with another distribution on PyPI (``trainer``, ...).
"""

from setuptools import find_packages, setup

APP_FOLDERS = ("environment", "actors", "trainer", "orchestrator")

setup(
    packages=find_packages(include=["mtasp", "mtasp.*"])
    + [f"mtasp.app.{folder}" for folder in APP_FOLDERS],
    package_dir={f"mtasp.app.{folder}": folder for folder in APP_FOLDERS},
)
