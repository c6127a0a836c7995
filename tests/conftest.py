"""Fixtures shared across the suite: real tasks, built once per module."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from mtasp.tasks.base import GoalTask
from mtasp.tasks.catalog import make_task


@pytest.fixture(scope="module")
def fetch_reach() -> Iterator[GoalTask]:
    pytest.importorskip("gymnasium_robotics")
    task = make_task("fetch-reach")
    yield task
    task.close()
