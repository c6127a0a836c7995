"""The locked install: requirements.lock pins all that pyproject.toml declares, with hashes, and is fresh."""

from __future__ import annotations

import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

from tests.helpers.services import REPO

PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())
MAKEFILE = (REPO / "Makefile").read_text()


def lock_pins(text: str) -> dict[str, Version]:
    """name -> pinned version of every entry of a uv/pip-tools lock file."""
    return {canonicalize_name(name): Version(version)
            for name, version in re.findall(r"^([A-Za-z0-9_.\-]+)==(\S+) \\$", text, re.M)}


def declared() -> list[Requirement]:
    """Every requirement of the project and its extras, less the extras' references to the project itself."""
    texts = [*PYPROJECT["project"]["dependencies"],
             *[t for extra in PYPROJECT["project"]["optional-dependencies"].values() for t in extra]]
    return [r for r in map(Requirement, texts) if canonicalize_name(r.name) != "mtasp"]


def test_every_declared_requirement_is_pinned_within_its_range():
    pins = lock_pins((REPO / "requirements.lock").read_text())
    for requirement in declared():
        name = canonicalize_name(requirement.name)
        assert name in pins, f"{name} is declared but not in requirements.lock: run `make lock`"
        assert requirement.specifier.contains(pins[name], prereleases=True), (requirement, pins[name])


def test_every_entry_has_hashes_and_the_pins_the_project_relies_on():
    text = (REPO / "requirements.lock").read_text()
    entries = re.split(r"^(?=[A-Za-z0-9_.\-]+==)", text, flags=re.M)[1:]
    assert len(entries) == len(lock_pins(text)) > 50
    for entry in entries:
        assert re.search(r"--hash=sha256:[0-9a-f]{64}", entry), entry.splitlines()[0]
    pins = lock_pins(text)
    assert pins["torch"] == Version("2.13.0+cpu")  # the CPU build (the file on this machine's disk)
    assert pins["mujoco"] == Version("3.11.0")
    assert "cogment" not in pins  # installed on its own, --no-deps (requirements-cogment.lock)


def test_make_setup_installs_from_the_locks_with_hashes_and_make_lock_uses_the_pinned_uv():
    assert "pip install --quiet --require-hashes -r $(LOCK)" in MAKEFILE
    assert "--require-hashes --no-deps --ignore-requires-python -r $(COGMENT_LOCK)" in MAKEFILE
    uv_pin = next(t for t in PYPROJECT["project"]["optional-dependencies"]["dev"] if t.startswith("uv=="))
    assert f"UV_VERSION := {uv_pin.split('==')[1]}" in MAKEFILE
    header = (REPO / "requirements.lock").read_text().splitlines()[1]
    assert header.startswith("#    uv pip compile pyproject.toml --extra dev --generate-hashes")


@pytest.mark.slow
def test_the_lock_is_what_uv_resolves_from_pyproject_now(tmp_path):
    """uv keeps the pins of an existing output file where they still fit: any change means the lock
    no longer resolves pyproject.toml (new releases on PyPI alone change nothing)."""
    uv = REPO / ".venv" / "bin" / "uv"
    if not uv.exists():
        pytest.skip("uv is not installed (make setup installs it)")
    flags = re.search(r"^LOCK_FLAGS := (.*?)(?<!\\)$", MAKEFILE.replace("\\\n", " "), re.M).group(1)
    wheels = Path("/opt/wheels")
    if not list(wheels.glob("torch-*.whl")):
        pytest.skip(f"this machine has no torch CPU wheel in {wheels}")
    flags = flags.replace("$(TORCH_WHEELS)", str(wheels)).split()
    shutil.copy(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    shutil.copy(REPO / "requirements.lock", tmp_path / "new.lock")
    command = [str(uv), "pip", "compile", "pyproject.toml", "--extra", "dev", *flags, "-o", "new.lock"]
    result = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    fresh = lock_pins((tmp_path / "new.lock").read_text())
    assert fresh == lock_pins((REPO / "requirements.lock").read_text()), "stale lock: run make lock"
