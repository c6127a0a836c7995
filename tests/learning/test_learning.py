"""The learning test: on FetchReach, a student with one teacher (ASP) beats the
no-curriculum baseline by a wide margin at the same budget of student environment steps.

Both runs use the default config (TD3 + hindsight; see docs/learning.md) and the same
evaluation goals. Measured on the 2-core development machine: the curriculum student is at
60-95% success after ~2,500 student steps, the no-curriculum student at ~5% (it needs
~7,000 to pass 90%). It takes about two minutes.
"""

from __future__ import annotations

import pytest

from mtasp.config import MTASPConfig, load_config
from mtasp.learning.loop import baseline_config, run_algorithm1

pytest.importorskip("gymnasium_robotics")

BUDGET = 2_500


@pytest.mark.slow
def test_one_teacher_beats_no_curriculum_on_fetch_reach() -> None:
    config = load_config(MTASPConfig, None, [
        "task=fetch-reach", "seed=0", "torch_threads=1", "curriculum.n_teachers=1",
        "curriculum.goals_per_teacher=4", "curriculum.episodes=1000",
        f"curriculum.student_step_budget={BUDGET}",
        "curriculum.eval_every=1000", "curriculum.eval_episodes=40"])  # evaluate at the end only
    rates = {}
    for baseline in ("mtasp", "no_curriculum"):
        rows = run_algorithm1(baseline_config(config, baseline)).rows
        assert BUDGET <= rows[-1]["student_env_steps"] < BUDGET + 4 * config.curriculum.student_steps
        rates[baseline] = rows[-1]["success_rate"]
    print(f"success on random goals after {BUDGET} student steps: {rates}")
    assert rates["mtasp"] >= 0.5, rates
    assert rates["mtasp"] >= rates["no_curriculum"] + 0.3, rates
