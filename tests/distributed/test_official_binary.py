"""``mtasp train --cogment PATH``: the official ``cogment`` executable runs the Cogment services.

The official binary cannot be fetched here, so PATH is a wrapper script that records each
command line it gets and runs ``.venv/bin/mtasp`` with it: ``cogment services orchestrator
...`` becomes ``mtasp services orchestrator ...``, which, given no ``--mtasp_extensions`` (the
official executable has none), behaves as the official orchestrator.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from tests.distributed.test_end_to_end import EPISODES, QUICK, mtasp, rows
from tests.helpers.services import VENV_BIN

pytest.importorskip("gymnasium_robotics")


def wrapper(tmp_path: Path) -> tuple[Path, Path]:
    calls = tmp_path / "cogment-calls.log"
    script = tmp_path / "bin" / "cogment"
    script.parent.mkdir()
    script.write_text(f'#!/bin/sh\necho "$*" >> {calls}\nexec {VENV_BIN / "mtasp"} "$@"\n')
    script.chmod(script.stat().st_mode | stat.S_IXUSR)
    return script, calls


@pytest.mark.slow
@pytest.mark.parametrize("discover", [False, True], ids=["endpoints", "discovered"])
def test_a_run_with_the_official_executable_for_the_cogment_services(tmp_path: Path, discover: bool):
    script, calls = wrapper(tmp_path)
    run_dir = tmp_path / "run"
    result = mtasp("train", *QUICK, "--cogment", str(script), "--set",
                   f"services.discover={str(discover).lower()}", "--run-dir", str(run_dir), "--no-progress")
    logs = "\n".join(f"--- {log.name}\n{log.read_text()[-2000:]}"
                     for log in sorted((run_dir / "logs").glob("*.log")))
    assert result.returncode == 0, f"{result.stderr}\n{logs}"
    lines = calls.read_text().splitlines()
    started = sorted(line.split()[1] for line in lines)
    assert started == sorted(["orchestrator", "model_registry"] + (["directory"] if discover else []))
    orchestrator = next(line for line in lines if line.startswith("services orchestrator"))
    assert "--mtasp_extensions" not in orchestrator  # the official semantics
    assert [int(r["episode"]) for r in rows(run_dir / "metrics.csv")] == list(range(1, EPISODES + 1))
    config = (run_dir / "config.yaml").read_text()
    assert f"cogment: {script}" in config  # kept for --resume


def test_cogment_that_is_not_an_executable_is_refused_before_anything_starts(tmp_path: Path):
    result = mtasp("train", *QUICK, "--cogment", str(tmp_path / "nowhere"), "--run-dir", str(tmp_path / "r"))
    assert result.returncode == 2
    assert f"--cogment: {tmp_path / 'nowhere'} is not an executable file" in result.stderr
    assert not (tmp_path / "r").exists()


def test_cogment_alone_takes_cogment_bin_or_path(tmp_path: Path, monkeypatch):
    from mtasp.errors import UserError
    from mtasp.stack.official import AUTO, resolve_cogment

    script, _ = wrapper(tmp_path)
    monkeypatch.setenv("COGMENT_BIN", str(script))
    assert resolve_cogment(AUTO) == str(script.resolve())
    monkeypatch.delenv("COGMENT_BIN")
    monkeypatch.setenv("PATH", f"{script.parent}{os.pathsep}{os.environ['PATH']}")
    assert resolve_cogment(AUTO) == str(script.resolve())
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    with pytest.raises(UserError, match="COGMENT_BIN is not set and there is no `cogment` on PATH"):
        resolve_cogment(AUTO)
