"""The Cogment SDK, installed without its stale pins: not declared, checked at import, named when missing."""

from __future__ import annotations

import importlib.metadata
import re
import subprocess
import sys
import tomllib

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from mtasp.sdk.requirement import COGMENT_VERSION, INSTALL_COMMAND, cogment_problem
from tests.helpers.services import REPO

PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())
DECLARED = {canonicalize_name(Requirement(text).name) for text in PYPROJECT["project"]["dependencies"]}


def without_cogment(code: str) -> subprocess.CompletedProcess:
    """``code`` in a fresh interpreter in which ``import cogment`` fails, as on a machine without it."""
    prelude = "import sys; sys.modules['cogment'] = None\n"
    return subprocess.run([sys.executable, "-c", prelude + code], capture_output=True, text=True, cwd=REPO,
                          timeout=120)


def test_cogment_is_not_declared_and_its_imports_are():
    names = {canonicalize_name(Requirement(t).name) for extra in PYPROJECT["project"]["optional-dependencies"]
             .values() for t in extra} | DECLARED
    assert "cogment" not in names
    # what the SDK needs at run time (its requirements without an extra), only at newer versions
    needs = [Requirement(text) for text in importlib.metadata.requires("cogment") or []]
    runtime = {canonicalize_name(r.name) for r in needs if not r.marker}
    assert runtime
    assert runtime <= DECLARED, runtime - DECLARED


def test_one_pinned_version_everywhere():
    makefile = (REPO / "Makefile").read_text()
    assert f"COGMENT_VERSION := {COGMENT_VERSION}" in makefile
    assert re.search(rf"^cogment=={re.escape(COGMENT_VERSION)} \\$",
                     (REPO / "requirements-cogment.lock").read_text(), re.M)
    assert importlib.metadata.version("cogment") == COGMENT_VERSION
    assert cogment_problem() is None


def test_a_service_without_cogment_fails_with_the_install_command():
    result = without_cogment("import mtasp.app.trainer")
    assert result.returncode == 1
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("mtasp.sdk.requirement.CogmentMissingError: the Cogment SDK is not installed")
    assert INSTALL_COMMAND in last


def test_the_cli_without_cogment_is_one_line_naming_the_command(tmp_path):
    for argv in (["services", "model_registry"], ["train", "--preset", "fetch-reach-quick", "--run-dir",
                                                  str(tmp_path / "run")]):
        result = without_cogment(f"from mtasp.cli import main; sys.exit(main({argv!r}))")
        assert result.returncode == 2, result.stderr
        lines = result.stderr.strip().splitlines()
        assert "Traceback" not in result.stderr, result.stderr
        assert len(lines) == 1, result.stderr
        assert "the Cogment SDK is not installed" in result.stderr
        assert INSTALL_COMMAND in result.stderr
    assert not (tmp_path / "run").exists()  # no service was started


def test_commands_that_need_no_cogment_work_without_it():
    result = without_cogment("from mtasp.cli import main; sys.exit(main(['config', 'show', '--preset', "
                             "'fetch-reach-quick']))")
    assert result.returncode == 0, result.stderr
    assert "n_teachers: 2" in result.stdout
