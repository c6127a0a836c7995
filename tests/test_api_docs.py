"""docs/api.md is a tested example: its ``python`` blocks run, in order, in one fresh interpreter."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from tests.helpers.services import REPO

DOC = REPO / "docs" / "api.md"


def python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, re.M | re.S)


def test_the_doc_has_the_four_parts():
    code = "\n".join(python_blocks(DOC.read_text()))
    for call in ("make_task(", "load_run_config(", "run_algorithm1(", "load_policy(",
                 'gym.make("MTASP/DrivingBlock-v0")'):
        assert call in code, call


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_the_api_example_runs_as_written(tmp_path):
    pytest.importorskip("pybullet")
    script = "\n\n".join(python_blocks(DOC.read_text()))
    result = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True,
                            timeout=600)
    assert result.returncode == 0, result.stderr[-4000:]
    lines = result.stdout.strip().splitlines()
    assert lines[0].startswith("driving-block (2,) ")
    assert lines[1] == "driving-block 2 3"
    assert [line.split()[0] for line in lines[2:5]] == ["0", "1", "2"]  # an evaluation row per episode
    assert re.fullmatch(r"(reached|did not reach) the goal after \d+ steps", lines[-1])
    assert (tmp_path / "runs" / "api-example" / "checkpoint" / "learner.json").is_file()
