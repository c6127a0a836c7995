"""TD3 (Fujimoto et al., 2018) with an optional behaviour-cloning term, in normalised actions.

The pieces are plain functions so that each can be tested alone:
:func:`smoothed_target_actions` (target policy smoothing, noise clipped),
:func:`td_target` (bootstraps through truncation, never through termination),
:func:`soft_update`, :func:`bc_loss`. :class:`TD3` strings them together: a critic step
on every update, an actor step and the soft target updates every ``policy_delay``.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn.functional import mse_loss

from mtasp.config.algorithm import TD3Config
from mtasp.learning.networks import CriticNet, PolicyNet

# The behaviour-cloning term's inputs: states (vector, maps), target actions, row mask.
BehaviourCloning = tuple[torch.Tensor, torch.Tensor | None, torch.Tensor, torch.Tensor]


@dataclass
class TensorBatch:
    """One minibatch as tensors. Actions are normalised to [-1, 1].

    The optional ``bc_*`` fields feed the behaviour-cloning term: the states it is
    evaluated on (``bc_vector``/``bc_maps``, which need not be the RL rows: demonstrations
    may be kept out of the RL loss), the target actions, and a 1.0/0.0 row mask.
    """

    vector: torch.Tensor
    maps: torch.Tensor | None
    action: torch.Tensor
    reward: torch.Tensor
    next_vector: torch.Tensor
    next_maps: torch.Tensor | None
    terminated: torch.Tensor
    truncated: torch.Tensor
    bc_vector: torch.Tensor | None = None
    bc_maps: torch.Tensor | None = None
    bc_target: torch.Tensor | None = None
    bc_mask: torch.Tensor | None = None

    def behaviour_cloning(self) -> BehaviourCloning | None:
        """``(bc_vector, bc_maps, bc_target, bc_mask)``, or None when the batch has no BC term."""
        if self.bc_target is None:
            return None
        if self.bc_vector is None or self.bc_mask is None:
            raise ValueError("a batch with bc_target needs bc_vector and bc_mask too")
        return self.bc_vector, self.bc_maps, self.bc_target, self.bc_mask


def smoothed_target_actions(policy_target: PolicyNet, vector: torch.Tensor, maps: torch.Tensor | None,
                            noise_std: float, noise_clip: float,
                            generator: torch.Generator | None = None) -> torch.Tensor:
    """a' = clip(pi'(s') + clip(N(0, noise_std), -noise_clip, noise_clip), -1, 1)."""
    action = policy_target(vector, maps)
    noise = torch.randn(action.shape, generator=generator, dtype=action.dtype) * noise_std
    return torch.clamp(action + noise.clamp(-noise_clip, noise_clip), -1.0, 1.0)


def td_target(reward: torch.Tensor, terminated: torch.Tensor, truncated: torch.Tensor,
              next_q: torch.Tensor, discount: float) -> torch.Tensor:
    """y = r + discount * (1 - terminated) * Q'(s', a').

    ``truncated`` is accepted and deliberately unused: a transition cut by a step limit
    still has a future, so it bootstraps; only reaching a terminal state (the goal, or the
    end of the teacher's game) stops the bootstrap. A transition can be both (the goal is
    reached on the last allowed step); termination wins.
    """
    del truncated
    return reward + discount * (1.0 - terminated.to(reward.dtype)) * next_q


@torch.no_grad()
def soft_update(target: nn.Module, online: nn.Module, tau: float) -> None:
    """target <- tau * online + (1 - tau) * target for parameters; buffers are copied."""
    for param, online_param in zip(target.parameters(), online.parameters(), strict=True):
        param.lerp_(online_param, tau)
    for buffer, online_buffer in zip(target.buffers(), online.buffers(), strict=True):
        buffer.copy_(online_buffer)  # normaliser statistics are not learnt: the target uses the same ones


def bc_loss(actions: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over masked rows of ||pi(s) - a_target||^2 (0 when no row is masked in)."""
    squared = ((actions - target) ** 2).sum(dim=1)
    return (squared * mask).sum() / mask.sum().clamp(min=1.0)


def policy_device_supports_fused(network: nn.Module) -> bool:
    """Whether the fused Adam runs on ``network``'s device (CPU and CUDA do)."""
    return next(network.parameters()).device.type in ("cpu", "cuda")


def _tensors(values: Iterable[torch.Tensor]) -> list[torch.Tensor]:
    return list(values)


def fused_adam(params: list[torch.Tensor], grads: Iterable[torch.Tensor], exp_avgs: list[torch.Tensor],
               exp_avg_sqs: list[torch.Tensor], steps: list[torch.Tensor], lr: float, beta1: float,
               beta2: float, eps: float) -> None:
    """One plain Adam step (``torch.optim.Adam``'s fused kernel) on already advanced ``steps``.

    The kernel walks each tensor's storage as if it were contiguous, so a transposed gradient
    would be applied transposed (``torch.optim``'s fused Adam has the same flaw with such a
    ``.grad``): gradients are made contiguous first (a no-op for the contiguous ones).
    """
    torch._fused_adam_(params, [grad.contiguous() for grad in grads], exp_avgs, exp_avg_sqs, [], steps,
                       amsgrad=False, lr=lr, beta1=beta1, beta2=beta2, weight_decay=0.0, eps=eps,
                       maximize=False)


class AdamStep:
    """``optimizer.step()`` of a plain Adam, on gradients given rather than read from ``.grad``.

    ``torch.optim.Adam.step`` walks its parameter groups, gathers the state lists, groups
    the tensors by device and opens a profiler range on every call, and its step counters
    are one tensor per parameter, each incremented: 140 us a step here against 20 us for
    the fused kernel itself, in a 64x64 update of about 2.8 ms. The first step goes through
    ``step()`` (so the state is created exactly as torch creates it); after it, this calls
    the same fused kernel on the state's own tensors, gathered once, with the step counters
    made views of one tensor that a single ``add_`` advances. The optimiser's state stays the
    source of truth (checkpoints read and load it): whenever its tensors are not the ones
    gathered (a ``load_state_dict``), they are gathered again. Bit for bit ``step()``'s
    result (``tests/learning/test_td3.py``).
    """

    def __init__(self, optimizer: torch.optim.Adam, params: list[torch.Tensor]) -> None:
        self.optimizer, self.params = optimizer, params
        group = optimizer.param_groups[0]
        self._fused = bool(group["fused"]) and len(optimizer.param_groups) == 1 and not (
            group["amsgrad"] or group["maximize"] or group["weight_decay"] or group["differentiable"]
            or isinstance(group["lr"], torch.Tensor))
        self._state: tuple[list[torch.Tensor], list[torch.Tensor], list[torch.Tensor]] | None = None
        self._counter: torch.Tensor | None = None

    def __call__(self, grads: tuple[torch.Tensor, ...]) -> None:
        state = self._gathered() if self._fused else None
        if state is None:
            self._through_torch(grads)
            return
        exp_avgs, exp_avg_sqs, steps = state
        assert self._counter is not None
        self._counter.add_(1)
        group = self.optimizer.param_groups[0]
        beta1, beta2 = group["betas"]
        fused_adam(self.params, grads, exp_avgs, exp_avg_sqs, steps, group["lr"], beta1, beta2, group["eps"])

    def _through_torch(self, grads: tuple[torch.Tensor, ...]) -> None:
        for param, grad in zip(self.params, grads, strict=True):
            param.grad = grad.contiguous()  # see fused_adam
        self.optimizer.step()
        for param in self.params:
            param.grad = None

    def _gathered(self) -> tuple[list[torch.Tensor], list[torch.Tensor], list[torch.Tensor]] | None:
        """The state lists, gathered again if the optimiser's state is not theirs; None before a step."""
        states = self.optimizer.state
        if self._state is not None and all(
                states[p].get("exp_avg") is m and states[p].get("step") is s
                for p, m, s in zip(self.params, self._state[0], self._state[2], strict=True)):
            return self._state
        if any(p not in states for p in self.params):
            return None
        steps = torch.stack([states[p]["step"].detach() for p in self.params])
        if bool((steps != steps[0]).any()):  # never after our own steps, which advance all together
            return None
        self._counter = steps
        views = list(steps.unbind())
        for param, view in zip(self.params, views, strict=True):
            states[param]["step"] = view
        self._state = ([states[p]["exp_avg"] for p in self.params],
                       [states[p]["exp_avg_sq"] for p in self.params], views)
        return self._state


class TD3:
    """One agent's TD3 learner: online and target networks, their optimisers, the update rule."""

    def __init__(self, policy: PolicyNet, critic: CriticNet, config: TD3Config,
                 generator: torch.Generator) -> None:
        self.config = config
        self.policy, self.critic = policy, critic
        self.policy_target = copy.deepcopy(policy).requires_grad_(False)
        self.critic_target = copy.deepcopy(critic).requires_grad_(False)
        self._optimizers: tuple[torch.optim.Adam, torch.optim.Adam] | None = None  # see optimizers()
        # The fused Adam is one kernel for all of a network's tensors: at 64x64, an update is
        # bound by per-call overhead, and the per-tensor loop was a fifth of it.
        self._fused = policy_device_supports_fused(policy)
        self.generator = generator
        # Parameter lists walked once here, not on every update.
        self._pairs = [(_tensors(t.parameters()), _tensors(o.parameters()), _tensors(t.buffers()),
                        _tensors(o.buffers()))
                       for t, o in ((self.policy_target, policy), (self.critic_target, critic))]
        self._policy_params = _tensors(policy.parameters())
        self._critic_params = _tensors(critic.parameters())
        self._steps: tuple[AdamStep, AdamStep] | None = None  # see optimizers()
        self.updates = 0          # critic updates so far
        self.actor_updates = 0

    def optimizers(self) -> tuple[torch.optim.Adam, torch.optim.Adam]:
        """The (policy, critic) Adams, built on first use.

        A process's first ``torch.optim`` optimiser imports ``torch._dynamo`` (about a second on
        this machine's cores); built lazily, it is not paid before a trainer publishes the
        initial weights the first trials wait for. An optimiser never built is one never
        stepped: its state is empty (:attr:`optimizers_built`, which checkpoints record).
        """
        if self._optimizers is None:
            # The parameters of the networks given at construction, as an eager build would have.
            self._optimizers = (
                torch.optim.Adam(self._policy_params, lr=self.config.actor_lr, fused=self._fused),
                torch.optim.Adam(self._critic_params, lr=self.config.critic_lr, fused=self._fused))
            self._steps = (AdamStep(self._optimizers[0], self._policy_params),
                           AdamStep(self._optimizers[1], self._critic_params))
        return self._optimizers

    def _adam_steps(self) -> tuple[AdamStep, AdamStep]:
        self.optimizers()
        assert self._steps is not None
        return self._steps

    @property
    def optimizers_built(self) -> bool:
        return self._optimizers is not None

    @property
    def policy_optimizer(self) -> torch.optim.Adam:
        return self.optimizers()[0]

    @property
    def critic_optimizer(self) -> torch.optim.Adam:
        return self.optimizers()[1]

    def networks(self) -> dict[str, PolicyNet | CriticNet]:
        return {"policy": self.policy, "critic": self.critic,
                "policy_target": self.policy_target, "critic_target": self.critic_target}

    def update(self, batch: TensorBatch, bc_weight: float = 0.0) -> dict[str, float]:
        """One critic step; every ``policy_delay``-th call also an actor step and soft updates."""
        metrics = self._critic_step(batch)
        self.updates += 1
        if self.updates % self.config.policy_delay == 0:
            metrics.update(self._actor_step(batch, bc_weight))
            self._soft_updates()
            self.actor_updates += 1
        return metrics

    @torch.no_grad()
    def _soft_updates(self) -> None:
        """:func:`soft_update` of both target networks, on the cached parameter lists."""
        for target, online, target_buffers, online_buffers in self._pairs:
            torch._foreach_lerp_(target, online, self.config.tau)
            torch._foreach_copy_(target_buffers, online_buffers)

    def _critic_step(self, batch: TensorBatch) -> dict[str, float]:
        c = self.config
        with torch.no_grad():
            next_action = smoothed_target_actions(self.policy_target, batch.next_vector, batch.next_maps,
                                                  c.target_noise, c.target_noise_clip, self.generator)
            q1_next, q2_next = self.critic_target(batch.next_vector, batch.next_maps, next_action)
            target = td_target(batch.reward, batch.terminated, batch.truncated,
                               torch.minimum(q1_next, q2_next), c.discount)
        q1, q2 = self.critic(batch.vector, batch.maps, batch.action)
        loss = mse_loss(q1, target) + mse_loss(q2, target)
        self._adam_steps()[1](torch.autograd.grad(loss, self._critic_params))
        return {"critic_loss": loss.item(), "q": q1.mean().item()}

    def _actor_step(self, batch: TensorBatch, bc_weight: float) -> dict[str, float]:
        actions = self.policy(batch.vector, batch.maps)
        # The actor loss needs gradients through the critic, not for its weights: the
        # gradients are taken for the policy's parameters alone (autograd.grad below).
        q1 = self.critic.q1_only(batch.vector, batch.maps, actions)
        # The L2 penalty on post-tanh actions (mean over batch and dimensions, as in the HER
        # baselines) keeps the actor off the +/-1 plateau, where tanh's gradient vanishes and
        # a saturated actor never recovers.
        penalty = (actions ** 2).mean()
        loss = -q1.mean() + self.config.action_l2 * penalty
        metrics = {"actor_q": float(q1.mean().detach()), "action_l2": float(penalty.detach())}
        cloning = batch.behaviour_cloning() if bc_weight > 0.0 else None
        if cloning is not None:
            bc_vector, bc_maps, bc_target, bc_mask = cloning
            bc = bc_loss(self.policy(bc_vector, bc_maps), bc_target, bc_mask)
            loss = loss + bc_weight * bc
            metrics["bc_loss"] = float(bc.detach())
        self._adam_steps()[0](torch.autograd.grad(loss, self._policy_params))
        metrics["actor_loss"] = float(loss.detach())
        return metrics
