"""TD3's pieces: target smoothing and its clip, the TD target, soft updates, delayed actor
updates, the BC term, and the action penalty."""

from __future__ import annotations

import copy
import itertools

import pytest
import torch

from mtasp.config import NetworkConfig, TD3Config
from mtasp.learning.networks import make_networks, run_mlp
from mtasp.learning.td3 import (
    TD3,
    AdamStep,
    TensorBatch,
    bc_loss,
    smoothed_target_actions,
    soft_update,
    td_target,
)
from tests.learning.toy import toy_spec

NET = NetworkConfig(hidden_sizes=(16,), normalize_inputs=False)


def _batch(size: int = 32, seed: int = 0) -> TensorBatch:
    g = torch.Generator().manual_seed(seed)
    vector = torch.randn(size, 6, generator=g)
    return TensorBatch(vector=vector, maps=None, action=torch.rand(size, 2, generator=g) * 2 - 1,
                       reward=torch.rand(size, generator=g), next_vector=vector + 0.1, next_maps=None,
                       terminated=torch.zeros(size), truncated=torch.zeros(size))


def _td3(**overrides: float) -> TD3:
    torch.manual_seed(0)
    policy, critic = make_networks(toy_spec(), "student", NET)
    return TD3(policy, critic, TD3Config(**overrides), torch.Generator().manual_seed(1))


def test_target_smoothing_noise_is_clipped_and_actions_stay_in_bounds() -> None:
    policy, _ = make_networks(toy_spec(), "student", NET)
    vector = torch.randn(4096, 6)
    clean = policy(vector)
    noisy = smoothed_target_actions(policy, vector, None, noise_std=10.0, noise_clip=0.3,
                                    generator=torch.Generator().manual_seed(0))
    deviation = (noisy - clean).abs()
    assert deviation.max() <= 0.3 + 1e-6
    # with std 10, almost every draw is clipped: the clip is the binding constraint
    inside = (clean.abs() < 0.6)
    assert torch.isclose(deviation[inside], torch.tensor(0.3)).float().mean() > 0.9
    assert noisy.abs().max() <= 1.0
    assert torch.equal(smoothed_target_actions(policy, vector, None, 0.0, 0.3), clean)


def test_td_target_bootstraps_on_truncation_but_not_on_termination() -> None:
    reward, next_q = torch.tensor([1.0, 1.0, 1.0, 1.0]), torch.tensor([10.0, 10.0, 10.0, 10.0])
    terminated = torch.tensor([0.0, 1.0, 0.0, 1.0])
    truncated = torch.tensor([0.0, 0.0, 1.0, 1.0])
    target = td_target(reward, terminated, truncated, next_q, discount=0.9)
    assert target.tolist() == [10.0, 1.0, 10.0, 1.0]


def test_soft_update_moves_parameters_by_tau_and_copies_buffers() -> None:
    online, target = torch.nn.BatchNorm1d(3), torch.nn.BatchNorm1d(3)
    with torch.no_grad():
        online.weight.fill_(1.0)
        target.weight.fill_(0.0)
        online.running_mean.fill_(5.0)
    soft_update(target, online, tau=0.25)
    assert torch.allclose(target.weight, torch.full((3,), 0.25))
    assert torch.equal(target.running_mean, online.running_mean)


def test_actor_and_targets_update_only_every_policy_delay_steps() -> None:
    td3 = _td3(policy_delay=3)
    snapshots = []
    for _ in range(6):
        metrics = td3.update(_batch())
        snapshots.append((td3.policy.torso[0].weight.clone(), td3.critic_target.q1[0].weight.clone(),
                          "actor_loss" in metrics))
    changed = [not torch.equal(a, b) for (a, _, _), (b, _, _) in itertools.pairwise(snapshots)]
    target_changed = [not torch.equal(a, b) for (_, a, _), (_, b, _) in itertools.pairwise(snapshots)]
    assert [s[2] for s in snapshots] == [False, False, True, False, False, True]
    assert changed == [False, True, False, False, True]       # steps 2->3 and 5->6
    assert target_changed == [False, True, False, False, True]
    assert (td3.updates, td3.actor_updates) == (6, 2)


def test_critic_learns_the_td_target_of_terminal_transitions() -> None:
    td3 = _td3(critic_lr=1e-2)
    batch = _batch()
    batch.terminated = torch.ones(32)  # target == reward exactly
    for _ in range(300):
        td3._critic_step(batch)
    q1, q2 = td3.critic(batch.vector, None, batch.action)
    assert torch.allclose(q1, batch.reward, atol=0.05)
    assert torch.allclose(q2, batch.reward, atol=0.05)


def test_bc_loss_is_zero_when_the_student_copies_the_teacher() -> None:
    td3 = _td3(policy_delay=1)
    batch = _batch()
    copied = td3.policy(batch.vector).detach()
    assert float(bc_loss(td3.policy(batch.vector).detach(), copied, torch.ones(32))) == 0.0
    assert float(bc_loss(copied, -copied, torch.ones(32))) > 0.0
    # masked-out rows do not count
    assert float(bc_loss(copied, -copied, torch.zeros(32))) == 0.0
    batch.bc_vector, batch.bc_target, batch.bc_mask = batch.vector, copied, torch.ones(32)
    assert td3.update(batch, bc_weight=1.0)["bc_loss"] == 0.0


def test_bc_term_pulls_the_actor_to_the_teacher_actions() -> None:
    td3 = _td3(policy_delay=1, actor_lr=1e-2, action_l2=0.0)
    batch = _batch()
    target = torch.full((32, 2), 0.5)
    batch.bc_vector, batch.bc_target, batch.bc_mask = batch.vector, target, torch.ones(32)
    for _ in range(200):
        td3.update(batch, bc_weight=100.0)
    assert float(bc_loss(td3.policy(batch.vector).detach(), target, torch.ones(32))) < 0.01


class _MoreIsBetter(torch.nn.Module):
    """Q(s, a) = sum(a): its gradient always says "larger actions"."""

    def forward(self, vector, maps, action):
        return action.sum(1), action.sum(1)

    def q1_only(self, vector, maps, action):  # what the actor step asks for
        return action.sum(1)


def test_action_penalty_keeps_the_actor_off_saturation() -> None:
    final = {}
    for weight in (0.0, 4.0):
        td3 = _td3(policy_delay=1, actor_lr=1e-2, action_l2=weight)
        td3.critic = _MoreIsBetter()
        batch = _batch()
        for _ in range(300):
            td3._actor_step(batch, 0.0)
        final[weight] = td3.policy(batch.vector).detach()
    assert float(final[0.0].min()) > 0.99  # saturated at the bound
    # -sum(a) + w * mean over the d = 2 dimensions of a^2 is smallest at a = d / (2w) = 0.25
    assert torch.allclose(final[4.0], torch.full_like(final[4.0], 0.25), atol=0.03)


def test_a_behaviour_cloning_term_needs_its_states_and_mask() -> None:
    batch = _batch(4)
    assert batch.behaviour_cloning() is None
    batch.bc_target = torch.zeros(4, 2)
    with pytest.raises(ValueError, match="bc_vector and bc_mask"):
        batch.behaviour_cloning()
    batch.bc_vector, batch.bc_mask = batch.vector, torch.ones(4)
    vector, maps, target, mask = batch.behaviour_cloning()
    assert vector is batch.vector
    assert maps is None
    assert target is batch.bc_target
    assert mask is batch.bc_mask


def _through_torch_only(td3: TD3) -> TD3:
    """``td3`` with every Adam step taken by ``torch.optim.Adam.step`` itself."""
    for step in td3._adam_steps():
        step._fused = False
    return td3


def _same_state(a: TD3, b: TD3) -> None:
    for name, network in a.networks().items():
        for (key, x), y in zip(network.state_dict().items(), b.networks()[name].state_dict().values(),
                               strict=True):
            assert torch.equal(x, y), f"{name}.{key}"
    for mine, theirs in zip(a.optimizers(), b.optimizers(), strict=True):
        for p, q in zip(mine.param_groups[0]["params"], theirs.param_groups[0]["params"], strict=True):
            for key in ("step", "exp_avg", "exp_avg_sq"):
                assert torch.equal(mine.state[p][key], theirs.state[q][key]), key


def test_the_direct_adam_step_is_torch_adams_bit_for_bit_also_after_a_state_reload() -> None:
    direct, reference = _td3(), _through_torch_only(_td3())
    for update in range(8):
        batch = _batch(seed=update)
        assert direct.update(batch) == reference.update(batch)
    _same_state(direct, reference)
    assert direct._adam_steps()[1]._state is not None  # the direct path was the one taken
    # A state loaded from elsewhere (a checkpoint's) replaces the tensors the direct step holds.
    for optimizer, saved in zip(direct.optimizers(), [o.state_dict() for o in reference.optimizers()],
                                strict=True):
        optimizer.load_state_dict(copy.deepcopy(saved))
    for update in range(8, 12):
        batch = _batch(seed=update)
        assert direct.update(batch) == reference.update(batch)
    _same_state(direct, reference)
    assert float(direct.critic_optimizer.state[direct._critic_params[0]]["step"]) == 12.0


def test_an_mlp_run_layer_by_layer_equals_the_module_call() -> None:
    policy, critic = make_networks(toy_spec(), "student", NetworkConfig(hidden_sizes=(16, 16)))
    vector, action = torch.randn(64, 6), torch.rand(64, 2) * 2 - 1
    x = torch.cat([critic.encoder(vector, None), action], dim=1)
    assert torch.equal(run_mlp(critic.q1, x), critic.q1(x))
    assert torch.equal(policy(vector), torch.tanh(policy.torso(policy.encoder(vector, None))))


def test_the_direct_adam_step_applies_a_transposed_gradient_as_it_is() -> None:
    """The fused kernel reads a tensor's storage as if contiguous; a transposed gradient must not
    be applied transposed (torch.optim's fused Adam would, given it as ``.grad``)."""
    weight = torch.zeros(4, 3, requires_grad=True)
    step = AdamStep(torch.optim.Adam([weight], lr=0.1, fused=True), [weight])
    grad = torch.arange(12.0).reshape(3, 4).t()  # [4, 3], not contiguous
    for _ in range(2):  # the first step through torch.optim, the second direct
        step((grad,))
    reference = torch.zeros(4, 3, requires_grad=True)
    adam = torch.optim.Adam([reference], lr=0.1, fused=True)
    for _ in range(2):
        reference.grad = grad.contiguous()
        adam.step()
    assert step._state is not None
    assert torch.equal(weight, reference)
