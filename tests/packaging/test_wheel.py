"""The wheel, outside the checkout: built, installed into a fresh venv in a temporary folder, and used.

The venv gets what a user's would: the wheel with its ``robotics`` extra, resolved by pip
with the lock's versions as constraints (from pip's cache and this machine's torch CPU
wheel; PyPI for anything else), then the Cogment SDK without its dependencies, exactly as
docs/install.md says. Every command runs from a folder outside the checkout, so nothing of
the checkout can be imported by accident.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from tests.helpers.services import REPO

TAKEN = {line.strip() for line in (Path(__file__).parent / "pypi_taken_names.txt").read_text().splitlines()
         if line.strip() and not line.startswith("#")}
COPY_IGNORE = shutil.ignore_patterns(".venv", ".git", "runs", "build", "dist", "*.egg-info", "__pycache__",
                                     ".pytest_cache", ".ruff_cache")


def run(argv: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {key: value for key, value in os.environ.items() if key not in ("PYTHONPATH", "VIRTUAL_ENV")}
    result = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert result.returncode == 0, f"{' '.join(argv)}\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    return result


def top_level_names(wheel: Path) -> set[str]:
    """The top-level importable names a wheel installs (from its RECORD of files)."""
    with zipfile.ZipFile(wheel) as archive:
        paths = archive.namelist()
    roots = {path.split("/", 1)[0] for path in paths}
    return {Path(root).stem for root in roots if not root.endswith((".dist-info", ".data"))}


def constraints_from_lock(path: Path) -> Path:
    """The lock's pins as a pip constraints file (pip takes no hashes there)."""
    pins = re.findall(r"^([A-Za-z0-9_.\-]+==\S+) \\$", (REPO / "requirements.lock").read_text(), re.M)
    path.write_text("\n".join(pins) + "\n")
    return path


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """(the wheel, the fresh venv's bin folder, a working folder), all outside the checkout."""
    root = tmp_path_factory.mktemp("wheel")
    assert REPO not in root.parents
    source = root / "source"
    shutil.copytree(REPO, source, ignore=COPY_IGNORE)  # the build writes into its source: not ours
    build = [sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(root / "dist")]
    run([*build, str(source)], cwd=root)
    wheel = next((root / "dist").glob("mtasp-*.whl"))
    venv = root / "venv"
    run([getattr(sys, "_base_executable", sys.executable), "-m", "venv", str(venv)], cwd=root)
    pip = [str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet"]
    run([*pip, f"{wheel}[robotics]", "-c", str(constraints_from_lock(root / "constraints.txt"))], cwd=root,
        timeout=1200)
    run([*pip, "--require-hashes", "--no-deps", "--ignore-requires-python", "-r",
         str(REPO / "requirements-cogment.lock")], cwd=root)
    work = root / "work"
    work.mkdir()
    return wheel, venv / "bin", work


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_the_wheel_carries_the_generated_spec_and_no_sources(installed):
    wheel, _, _ = installed
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
    assert {"mtasp/spec/generated/cog_settings.py", "mtasp/spec/generated/mtasp_pb2.py",
            "mtasp/spec/generated/mtasp_pb2.pyi", "mtasp/py.typed",
            "mtasp/config/presets/fetch-reach-quick.yaml", "mtasp/app/trainer/__main__.py"} <= names
    sources = ("tests/", "protos/", "benchmarks/", "cogment.yaml")
    assert not any(name.startswith(sources) for name in names)


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_every_top_level_name_imports_and_none_is_taken_on_pypi(installed):
    wheel, bin_dir, work = installed
    names = top_level_names(wheel)
    assert names == {"mtasp"}, names
    assert {"trainer", "environment", "actors", "orchestrator"} <= TAKEN  # the list covers the app folders
    assert not names & TAKEN, f"the wheel installs names PyPI projects own: {sorted(names & TAKEN)}"
    packages = [*sorted(names), "mtasp.app.environment", "mtasp.app.actors", "mtasp.app.trainer",
                "mtasp.app.orchestrator", "mtasp.embedded.orchestrator", "mtasp.embedded.model_registry"]
    code = ("import importlib, importlib.util\n"
            f"for name in {packages!r}:\n"
            "    module = importlib.import_module(name)\n"
            "    assert 'site-packages' in module.__file__, module.__file__\n"
            "from mtasp.spec import cog_settings\n"
            "print([c.name for c in cog_settings.actor_classes])\n"
            "for name in ('trainer', 'environment', 'actors', 'orchestrator'):\n"
            "    assert importlib.util.find_spec(name) is None, name\n")
    result = run([str(bin_dir / "python"), "-c", code], cwd=work)
    assert result.stdout.strip() == "['teacher', 'student', 'intern']"


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_config_show_and_a_two_episode_local_run_outside_the_checkout(installed):
    _, bin_dir, work = installed
    shown = run([str(bin_dir / "mtasp"), "config", "show", "--preset", "fetch-reach-quick"], cwd=work).stdout
    assert "n_teachers: 2" in shown
    assert "# int: N, the number of teachers." in shown
    overrides = ["curriculum.episodes=2", "curriculum.n_teachers=2",
                 "curriculum.goals_per_teacher=2", "curriculum.eval_every=1", "curriculum.eval_episodes=3",
                 "curriculum.teacher_steps=5", "curriculum.student_steps=5", "td3.batch_size=8",
                 "curriculum.student_updates_per_episode=2", "curriculum.teacher_updates_per_goal=1",
                 "network.hidden_sizes=[16, 16]"]
    sets = [arg for override in overrides for arg in ("--set", override)]
    local = [str(bin_dir / "mtasp"), "local", "--preset", "fetch-reach-quick", *sets, "--run-dir", "local"]
    run([*local, "--quiet"], cwd=work)
    rows = (work / "local" / "eval.csv").read_text().splitlines()
    assert rows[0].startswith("episode,")
    assert [row.split(",")[0] for row in rows[1:]] == ["0", "1", "2"]
