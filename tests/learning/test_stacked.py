"""Stacked TD3 updates equal one-by-one updates: same seeds, same rollouts, same minibatches.

Two learners are built from one config (one with ``stack_updates`` off), fed the same
rollouts, and updated over several episodes; every agent's online and target networks,
Adam moments and step counts, update counters and metrics must then agree.

Tolerance: ``rtol=1e-4, atol=1e-5``. The stacked layers are ``baddbmm`` where the
one-by-one ones are ``addmm``, and Adam's bias corrections are per-agent tensors rather
than Python floats, so sums round differently (about 1e-7 per step); a wrong batch, a
mixed-up Adam state or a missed actor step is off by 1e-3 or more after one update.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from mtasp.learning.learner import MTASPLearner, stack_groups
from mtasp.learning.loop import collect_rollout
from mtasp.learning.policy import Policy
from mtasp.learning.stacked import StackedAdam, stack_modules
from tests.learning.conftest import tiny_config
from tests.learning.toy import ToyTask

RTOL, ATOL = 1e-4, 1e-5


def _feed(learners: list[MTASPLearner], task: ToyTask, episode: int) -> None:
    """One episode of rollouts, played with the first learner's policies, observed by all."""
    leader, c = learners[0], learners[0].config.curriculum
    policies = {name: Policy(leader.spec, agent.role, leader.config.network)
                for name, agent in leader.agents.items()}
    for name, policy in policies.items():
        policy.load_bytes(leader.policy_bytes(name))
    rng = np.random.default_rng(episode)
    for i in range(c.n_teachers * c.goals_per_teacher):
        k = i // c.goals_per_teacher
        rollout = collect_rollout(task, policies[f"teacher/{k}"], policies["student"], c,
                                  seed=1000 * episode + i, rng=rng, explore_sigma=0.5,
                                  intern_policy=policies.get("intern"), teacher_index=k, episode=episode)
        for learner in learners:
            learner.observe(rollout)


def _assert_same_agents(stacked: MTASPLearner, single: MTASPLearner) -> None:
    for name, agent in single.agents.items():
        other = stacked.agents[name].td3
        assert (other.updates, other.actor_updates) == (agent.td3.updates, agent.td3.actor_updates), name
        for net, module in agent.td3.networks().items():
            theirs = other.networks()[net].state_dict()
            for key, value in module.state_dict().items():
                torch.testing.assert_close(theirs[key], value, rtol=RTOL, atol=ATOL,
                                           msg=f"{name} {net}.{key}")
        for opt in ("policy_optimizer", "critic_optimizer"):
            mine, theirs = getattr(agent.td3, opt).state_dict(), getattr(other, opt).state_dict()
            assert mine["state"].keys() == theirs["state"].keys(), f"{name} {opt}"
            for index, state in mine["state"].items():
                assert float(theirs["state"][index]["step"]) == float(state["step"])
                for key in ("exp_avg", "exp_avg_sq"):
                    torch.testing.assert_close(theirs["state"][index][key], state[key], rtol=RTOL, atol=ATOL,
                                               msg=f"{name} {opt} {index} {key}")


@pytest.mark.parametrize(("task_name", "overrides"), [
    ("toy-point", ["curriculum.n_teachers=3", "curriculum.train_intern=true"]),
    ("toy-map", ["curriculum.n_teachers=2", "curriculum.train_intern=true"]),
    ("toy-point", ["curriculum.n_teachers=2", "curriculum.train_intern=true",
                   "curriculum.bc_mode=teacher_policy", "curriculum.demos_in_rl=false"]),
])
def test_stacked_updates_match_one_by_one_updates(task_name: str, overrides: list[str]) -> None:
    task = ToyTask(with_map=task_name == "toy-map")
    config = tiny_config(task_name, *overrides)
    single = MTASPLearner(task.spec, config, success_fn=task.is_success)
    stacked = MTASPLearner(task.spec, config, success_fn=task.is_success)
    single.config = dataclasses.replace(config, stack_updates=False)
    groups: list[list[str]] = []
    for episode in range(4):
        _feed([single, stacked], task, episode)
        groups += stack_groups(stacked.agents, stacked._update_plan())
        expected, got = single.update(), stacked.update()
        assert got.keys() == expected.keys()
        for key, value in expected.items():
            assert got[key] == pytest.approx(value, rel=RTOL, abs=ATOL), key
    # the stacked path did run, for the teachers and for the student with the intern (whose
    # batches differ in size: the student's holds demonstrations)
    assert [f"teacher/{k}" for k in range(config.curriculum.n_teachers)] in groups
    assert ["student", "intern"] in groups
    assert single.counters == stacked.counters
    _assert_same_agents(stacked, single)


def test_agents_stack_by_architecture_update_count_and_policy_delay_phase() -> None:
    task = ToyTask()
    learner = MTASPLearner(task.spec, tiny_config("toy-point", "curriculum.n_teachers=3",
                                                  "curriculum.train_intern=true"), success_fn=task.is_success)
    plan = {"teacher/0": 8, "teacher/1": 8, "teacher/2": 8, "student": 4, "intern": 4}
    teachers = ["teacher/0", "teacher/1", "teacher/2"]
    assert stack_groups(learner.agents, plan) == [teachers, ["student", "intern"]]
    learner.agents["intern"].td3.updates = 1  # one critic step ahead: its actor step falls elsewhere
    assert stack_groups(learner.agents, plan) == [teachers, ["student"], ["intern"]]


@pytest.mark.parametrize("head_start", [0, 3])
def test_stacked_adam_is_each_agents_own_adam(head_start: int) -> None:
    """Equal step counts (the foreach path) and unequal ones (per-agent bias corrections)."""
    torch.manual_seed(0)
    modules = [torch.nn.Linear(5, 3), torch.nn.Linear(5, 3)]
    optimizers = [torch.optim.Adam(m.parameters(), lr=1e-2) for m in modules]
    x = torch.randn(8, 5)
    for _ in range(head_start):  # the first agent has stepped before: its bias corrections differ
        modules[0](x).pow(2).sum().backward()
        optimizers[0].step()
        optimizers[0].zero_grad()
    stack, names = stack_modules(modules, trainable=True)
    adam = StackedAdam(stack, names, optimizers, modules)
    for _ in range(4):
        out = torch.baddbmm(stack["bias"].unsqueeze(1), x.expand(2, 8, 5), stack["weight"].transpose(1, 2))
        adam.step(list(torch.autograd.grad(out.pow(2).sum(), [stack[n] for n in names])))
        for module, optimizer in zip(modules, optimizers, strict=True):
            optimizer.zero_grad()
            module(x).pow(2).sum().backward()
            optimizer.step()
    for i, module in enumerate(modules):
        for name, value in module.named_parameters():
            torch.testing.assert_close(stack[name][i].detach(), value.detach(), rtol=RTOL, atol=ATOL)
    assert adam.steps.tolist() == [4 + head_start, 4]
