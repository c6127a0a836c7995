"""The allocator thresholds stop the stacked update's activations from page-faulting on every call.

The case is the one ``benchmarks/allocator.py`` measures: a fresh process whose learner
stacks 8 FetchReach-shaped teachers (``[8, 256, 64]`` activations, 512 KiB each). Under
glibc's default thresholds its updates fault in 400-1,300 pages each (in every fresh
process measured); with the thresholds, next to none. Each case runs in a fresh
interpreter: the thresholds are process-wide and cannot be undone.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from mtasp.learning.allocator import keep_freed_memory

PROBE = """
import json, resource, sys
import numpy as np
import torch
torch.set_num_threads(1)
from mtasp.config import MTASPConfig, load_config
from mtasp.learning import allocator
from mtasp.learning.learner import MTASPLearner
from mtasp.learning.stacked import StackedTD3
from mtasp.tasks import task_spec
if sys.argv[1] == "default":
    allocator.keep_defaults()  # before the learner, which would set the thresholds
n, count = 8, 1024
overrides = ["task=fetch-reach", "td3.batch_size=256", f"curriculum.n_teachers={n}"]
config = load_config(MTASPConfig, None, overrides)
spec = task_spec("fetch-reach")
learner = MTASPLearner(spec, config, success_fn=lambda a, d: np.zeros(np.shape(a)[:-1], bool))
rng = np.random.default_rng(0)
teachers = [learner.agents[f"teacher/{k}"] for k in range(n)]
def vectors():
    return rng.normal(size=(count, *spec.observation.shape)).astype(np.float32)
for teacher in teachers:
    teacher.add({"vector": vectors(), "next_vector": vectors(),
                 "action": rng.uniform(-1, 1, (count, *spec.action.shape)).astype(np.float32),
                 "reward": np.zeros(count, np.float32), "terminated": np.zeros(count, bool),
                 "truncated": np.zeros(count, bool), "teacher": np.zeros(count, np.int16)})
stacked = StackedTD3([t.td3 for t in teachers])
def update():
    stacked.update([learner.minibatch(t) for t in teachers], [0.0] * n)
for _ in range(20):
    update()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(30):
    update()
faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 30
print(json.dumps({"thresholds": allocator.keep_freed_memory(), "faults_per_update": faults}))
"""


def faults_per_update(variant: str) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE, variant], check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_stacked_updates_stop_page_faulting_under_the_thresholds():
    if not keep_freed_memory():
        pytest.skip("not glibc: mallopt is absent")
    default, kept = faults_per_update("default"), faults_per_update("thresholds")
    assert (default["thresholds"], kept["thresholds"]) == (False, True)
    assert default["faults_per_update"] > 200, default  # 128 pages per freshly mapped activation
    assert kept["faults_per_update"] < 50, kept  # 6-10 measured


def test_keep_freed_memory_is_idempotent():
    first = keep_freed_memory()
    assert keep_freed_memory() is first
