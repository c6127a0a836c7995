"""A pool of built tasks, so that a service reuses simulators across trials.

Building a simulator (a MuJoCo model, a PyBullet world) costs far more than a trial's
``reset``; a service that runs many trials keeps the tasks it built, one per trial in
flight, keyed by task name and options. A task whose trial failed is closed, not reused.
"""

from __future__ import annotations

import json
import threading
from collections import defaultdict

from mtasp.tasks.base import GoalTask
from mtasp.tasks.catalog import make_task


class TaskPool:
    """Thread-safe: ``acquire`` and ``release`` are called from worker threads."""

    def __init__(self) -> None:
        self._idle: dict[tuple[str, str], list[GoalTask]] = defaultdict(list)
        self._lock = threading.Lock()
        self.built = 0

    @staticmethod
    def key(name: str, options_json: str) -> tuple[str, str]:
        options = json.loads(options_json or "{}")
        if not isinstance(options, dict):
            raise ValueError(f"task options must be a JSON object, got {options_json!r}")
        return name, json.dumps(options, sort_keys=True)

    def acquire(self, name: str, options_json: str = "{}") -> GoalTask:
        """An idle task of that name and options, or a newly built one."""
        key = self.key(name, options_json)
        with self._lock:
            if self._idle[key]:
                return self._idle[key].pop()
            self.built += 1
        return make_task(name, **json.loads(key[1]))

    def release(self, task: GoalTask, name: str, options_json: str = "{}", healthy: bool = True) -> None:
        """Give ``task`` back for the next trial (or close it when its trial failed)."""
        if not healthy:
            task.close()
            return
        with self._lock:
            self._idle[self.key(name, options_json)].append(task)

    def close(self) -> None:
        with self._lock:
            tasks = [task for idle in self._idle.values() for task in idle]
            self._idle.clear()
        for task in tasks:
            task.close()
