"""Stacked TD3: the updates of several agents with one architecture as one batched computation.

N agents with the same networks (the N teachers; the student and the intern) each take
one TD3 step per call of :meth:`StackedTD3.update`, but every layer runs once for all of
them: their parameters are stacked on a leading agent axis and a ``Linear`` layer becomes
one ``baddbmm`` (``[N, B, in] @ [N, in, out]``). On a CPU, a 64x64 TD3 update is bound
by per-call overhead, so N agents cost little more than one.

Each agent keeps everything of its own: its minibatch (rows padded to the longest batch
and masked out of every mean), its parameters, its target networks, its Adam moments and
step counts, its exploration generator. Gradients do not mix: the losses are summed over
agents, and agent i's loss depends on agent i's parameters only. The per-agent modules and
optimisers stay the source of truth: :class:`StackedTD3` gathers them when built and
writes them back in :meth:`StackedTD3.scatter`, so checkpoints, publishing and the
one-by-one path see ordinary :class:`~mtasp.learning.td3.TD3` objects. The result equals
one-by-one updates up to float rounding (``tests/learning/test_stacked.py`` states the
tolerance).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn.functional import conv2d, pad

from mtasp.learning.networks import CriticNet, ObservationEncoder, PolicyNet, RunningNormalizer
from mtasp.learning.td3 import TD3, BehaviourCloning, TensorBatch, fused_adam

Stack = dict[str, torch.Tensor]
"""One network's parameters and buffers, each with a leading agent axis: name -> [N, ...]."""


# --------------------------------------------------------------------------- stacked forward passes


def _linear(stack: Stack, name: str, x: torch.Tensor) -> torch.Tensor:
    return torch.baddbmm(stack[f"{name}.bias"].unsqueeze(1), x, stack[f"{name}.weight"].transpose(1, 2))


def _conv(layer: nn.Conv2d, stack: Stack, name: str, x: torch.Tensor) -> torch.Tensor:
    def one(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        return conv2d(x, weight, bias, layer.stride, layer.padding)

    return torch.func.vmap(one)(x, stack[f"{name}.weight"], stack[f"{name}.bias"])


def _sequential(layers: nn.Sequential, stack: Stack, prefix: str, x: torch.Tensor) -> torch.Tensor:
    """``layers`` (Linear, Conv2d, ReLU, Flatten) on ``x`` with a leading agent axis."""
    for index, layer in enumerate(layers):
        name = f"{prefix}.{index}"
        if isinstance(layer, nn.Linear):
            x = _linear(stack, name, x)
        elif isinstance(layer, nn.Conv2d):
            x = _conv(layer, stack, name, x)
        elif isinstance(layer, nn.ReLU):
            # In place: a fresh [N, B, width] tensor per layer is what costs, at N agents' size
            # (the layer before never needs its output back for its own gradient).
            x = torch.relu_(x) if isinstance(layers[index - 1], nn.Linear) else torch.relu(x)
        elif isinstance(layer, nn.Flatten):
            x = x.flatten(2)
        else:
            raise TypeError(f"no stacked form for layer {type(layer).__name__} ({name})")
    return x


def _normalize(normalizer: RunningNormalizer, stack: Stack, name: str, x: torch.Tensor) -> torch.Tensor:
    if not normalizer.enabled:
        return x
    std = torch.sqrt(stack[f"{name}.var"] + 1e-8).to(x.dtype).unsqueeze(1)
    mean = stack[f"{name}.mean"].to(x.dtype).unsqueeze(1)
    return torch.clamp((x - mean) / std, -normalizer.clip, normalizer.clip)


def _encode(encoder: ObservationEncoder, stack: Stack, vector: torch.Tensor,
            maps: torch.Tensor | None) -> torch.Tensor:
    """:meth:`ObservationEncoder.forward`, stacked."""
    features = _normalize(encoder.normalizer, stack, "encoder.normalizer", vector)
    if encoder.map_encoder is None:
        return features
    if maps is None:
        raise ValueError("this network encodes maps, but the batch has none")
    convs = _sequential(encoder.map_encoder.convs, stack, "encoder.map_encoder.convs", maps)
    head = _sequential(encoder.map_encoder.head, stack, "encoder.map_encoder.head", convs)
    return torch.cat([features, head], dim=2)


def policy_forward(template: PolicyNet, stack: Stack, vector: torch.Tensor,
                   maps: torch.Tensor | None) -> torch.Tensor:
    """:meth:`PolicyNet.forward` for N agents: ``[N, B, ...]`` inputs -> ``[N, B, action]``."""
    features = _encode(template.encoder, stack, vector, maps)
    return torch.tanh(_sequential(template.torso, stack, "torso", features))


def critic_forward(template: CriticNet, stack: Stack, vector: torch.Tensor, maps: torch.Tensor | None,
                   action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """:meth:`CriticNet.forward` for N agents: each Q ``[N, B]``."""
    x = torch.cat([_encode(template.encoder, stack, vector, maps), action], dim=2)
    q1 = _sequential(template.q1, stack, "q1", x).squeeze(2)
    return q1, _sequential(template.q2, stack, "q2", x).squeeze(2)


def critic_q1_forward(template: CriticNet, stack: Stack, vector: torch.Tensor, maps: torch.Tensor | None,
                      action: torch.Tensor) -> torch.Tensor:
    """:meth:`CriticNet.q1_only` for N agents: ``[N, B]`` (the actor loss needs no Q2)."""
    x = torch.cat([_encode(template.encoder, stack, vector, maps), action], dim=2)
    return _sequential(template.q1, stack, "q1", x).squeeze(2)


def stack_modules(modules: list[nn.Module], trainable: bool) -> tuple[Stack, list[str]]:
    """The modules' parameters and buffers stacked (copies); the parameter names (leaves if ``trainable``)."""
    names = [name for name, _ in modules[0].named_parameters()]
    states = [m.state_dict() for m in modules]
    stack = {key: torch.stack([s[key].detach() for s in states]) for key in states[0]}
    for name in names:
        stack[name].requires_grad_(trainable)
    return stack, names


# --------------------------------------------------------------------------- Adam, per agent


def _adam_settings(optimizer: torch.optim.Adam) -> tuple[float, float, float, float]:
    """(lr, beta1, beta2, eps) of a plain Adam (a checkpoint gives the betas back as a list)."""
    group = optimizer.param_groups[0]
    if group["weight_decay"] or group["amsgrad"] or group["maximize"]:
        raise ValueError("stacked updates implement plain Adam (no weight decay, amsgrad or maximize)")
    beta1, beta2 = group["betas"]
    return float(group["lr"]), float(beta1), float(beta2), float(group["eps"])


class StackedAdam:
    """Adam (as ``torch.optim.Adam`` with its defaults) on stacked tensors, one step count per agent.

    Adam is elementwise, so stacked moments are exactly each agent's own moments; only
    the bias corrections depend on the agent, through its step count. Starts from (and
    :meth:`write_back` returns to) the agents' own ``torch.optim.Adam`` states.
    """

    def __init__(self, stack: Stack, names: list[str], optimizers: list[torch.optim.Adam],
                 modules: list[nn.Module]) -> None:
        settings = {_adam_settings(optimizer) for optimizer in optimizers}
        if len(settings) != 1:
            raise ValueError(f"stacked agents need the same Adam settings, got {sorted(settings)}")
        self.lr, self.beta1, self.beta2, self.eps = settings.pop()
        self.stack, self.names = stack, names
        params = [dict(m.named_parameters()) for m in modules]
        first = [opt.state.get(p[names[0]], {}) for opt, p in zip(optimizers, params, strict=True)]
        self.steps = torch.tensor([float(s.get("step", 0.0)) for s in first], dtype=torch.float64)
        self.exp_avg = {name: self._moment(optimizers, params, name, "exp_avg") for name in names}
        self.exp_avg_sq = {name: self._moment(optimizers, params, name, "exp_avg_sq") for name in names}

    @staticmethod
    def _moment(optimizers: list[torch.optim.Adam], params: list[dict], name: str, key: str) -> torch.Tensor:
        moments = []
        for optimizer, p in zip(optimizers, params, strict=True):
            state = optimizer.state.get(p[name], {})
            moments.append(state[key].detach().clone() if key in state else torch.zeros_like(p[name]))
        return torch.stack(moments)

    @torch.no_grad()
    def step(self, grads: list[torch.Tensor]) -> None:
        self.steps += 1
        if bool((self.steps == self.steps[0]).all()):
            self._step_together(grads)
        else:
            self._step_apart(grads)

    def _step_together(self, grads: list[torch.Tensor]) -> None:
        """Every agent at the same step count (the teachers always are): the fused Adam kernel.

        It is the kernel each agent's own ``torch.optim.Adam`` runs (``fused=True``), here on the
        stacked tensors with one shared step count; one call instead of seven foreach passes.
        """
        step = torch.tensor(float(self.steps[0]), dtype=torch.float32)
        params = [self.stack[name] for name in self.names]
        moments = [self.exp_avg[name] for name in self.names]
        squares = [self.exp_avg_sq[name] for name in self.names]
        # A weight's gradient through the transposed weight of _linear is not contiguous: fused_adam
        # makes it so.
        fused_adam(params, grads, moments, squares, [step] * len(params), self.lr, self.beta1, self.beta2,
                   self.eps)

    def _step_apart(self, grads: list[torch.Tensor]) -> None:
        """Agents at different step counts (an intern that started later): per-agent corrections."""
        step_size = (self.lr / (1 - self.beta1 ** self.steps)).to(torch.float32)
        bias2_sqrt = ((1 - self.beta2 ** self.steps) ** 0.5).to(torch.float32)
        for name, grad in zip(self.names, grads, strict=True):
            param, m, v = self.stack[name], self.exp_avg[name], self.exp_avg_sq[name]
            shape = (-1,) + (1,) * (param.dim() - 1)
            m.lerp_(grad, 1 - self.beta1)
            v.mul_(self.beta2).addcmul_(grad, grad, value=1 - self.beta2)
            denom = (v.sqrt() / bias2_sqrt.view(shape)).add_(self.eps)
            param.sub_(m / denom * step_size.view(shape))

    def write_back(self, optimizers: list[torch.optim.Adam], modules: list[nn.Module]) -> None:
        """Each agent's moments and step count into its own optimiser's state."""
        for i, (optimizer, module) in enumerate(zip(optimizers, modules, strict=True)):
            if self.steps[i] == 0:
                continue
            for name, param in module.named_parameters():
                optimizer.state[param] = {"step": torch.tensor(float(self.steps[i]), dtype=torch.float32),
                                          "exp_avg": self.exp_avg[name][i].clone(),
                                          "exp_avg_sq": self.exp_avg_sq[name][i].clone()}


# --------------------------------------------------------------------------- batches


@dataclass
class StackedBatch:
    """N agents' minibatches stacked ``[N, B, ...]``, rows padded to the longest; ``rows`` masks them."""

    vector: torch.Tensor
    maps: torch.Tensor | None
    action: torch.Tensor
    reward: torch.Tensor
    next_vector: torch.Tensor
    next_maps: torch.Tensor | None
    terminated: torch.Tensor
    rows: torch.Tensor          # [N, B]: 1.0 for a real row, 0.0 for padding
    sizes: list[int]
    bc: StackedCloning | None = None


@dataclass
class StackedCloning:
    """The BC term's inputs of N agents ``[N, B_bc, ...]``; ``mask`` is 0 on padding and where no BC is."""

    vector: torch.Tensor
    maps: torch.Tensor | None
    target: torch.Tensor
    mask: torch.Tensor


def _pad_stack(tensors: list[torch.Tensor], rows: int) -> torch.Tensor:
    if all(len(t) == rows for t in tensors):
        return torch.stack(tensors)
    return torch.stack([pad(t, (0, 0) * (t.dim() - 1) + (0, rows - len(t))) for t in tensors])


def stack_batches(batches: list[TensorBatch], bc_weights: list[float]) -> StackedBatch:
    """The agents' own minibatches as one :class:`StackedBatch` (BC rows only where the weight is > 0)."""
    sizes = [len(b.action) for b in batches]
    rows = max(sizes)

    def field(name: str) -> torch.Tensor:
        return _pad_stack([getattr(b, name) for b in batches], rows)

    def maps(name: str) -> torch.Tensor | None:
        values = [getattr(b, name) for b in batches]
        if all(v is None for v in values):
            return None
        if any(v is None for v in values):
            raise ValueError(f"stacked batches must all carry {name}, or none")
        return _pad_stack(values, rows)

    dtype = batches[0].reward.dtype
    mask = _pad_stack([torch.ones(n, dtype=dtype) for n in sizes], rows)
    cloning = [b.behaviour_cloning() if w > 0.0 else None
               for b, w in zip(batches, bc_weights, strict=True)]
    return StackedBatch(field("vector"), maps("maps"), field("action"), field("reward"),
                        field("next_vector"), maps("next_maps"), field("terminated").to(dtype), mask, sizes,
                        _stack_bc(cloning) if any(c is not None for c in cloning) else None)


def _stack_bc(cloning: list[BehaviourCloning | None]) -> StackedCloning:
    """The BC inputs of the agents that have them; the others get rows of zeros, masked out."""
    present = [c for c in cloning if c is not None]
    rows = max(len(target) for _, _, target, _ in present)
    vector, maps, target, mask = present[0]

    def stacked(values: list[torch.Tensor | None], like: torch.Tensor) -> torch.Tensor:
        return _pad_stack([v if v is not None else torch.zeros_like(like[:0]) for v in values], rows)

    return StackedCloning(
        vector=stacked([c[0] if c else None for c in cloning], vector),
        maps=None if maps is None else stacked([c[1] if c else None for c in cloning], maps),
        target=stacked([c[2] if c else None for c in cloning], target),
        mask=stacked([c[3] if c else None for c in cloning], mask))


def _row_mean(values: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """Per agent, the mean of ``values`` ``[N, B]`` over its real rows."""
    return (values * rows).sum(1) / rows.sum(1)


# --------------------------------------------------------------------------- the stacked learner


class StackedTD3:
    """N :class:`TD3` learners with one architecture, updated together; :meth:`scatter` writes them back."""

    def __init__(self, learners: list[TD3]) -> None:
        if len({t.updates % t.config.policy_delay for t in learners}) != 1:
            raise ValueError("stacked TD3 learners must be at the same point of the policy delay")
        self.learners, self.config = learners, learners[0].config
        self.policy_template, self.critic_template = learners[0].policy, learners[0].critic
        self.policy, self.policy_names = stack_modules([t.policy for t in learners], True)
        self.critic, self.critic_names = stack_modules([t.critic for t in learners], True)
        self.policy_target, _ = stack_modules([t.policy_target for t in learners], False)
        self.critic_target, _ = stack_modules([t.critic_target for t in learners], False)
        self.policy_adam = StackedAdam(self.policy, self.policy_names, [t.policy_optimizer for t in learners],
                                       [t.policy for t in learners])
        self.critic_adam = StackedAdam(self.critic, self.critic_names, [t.critic_optimizer for t in learners],
                                       [t.critic for t in learners])
        self.done, self.actor_updates = 0, 0   # steps taken here, not yet written back

    def update(self, batches: list[TensorBatch], bc_weights: list[float]) -> list[dict[str, float]]:
        """One TD3 step of every agent on its own batch (:meth:`TD3.update`); each agent's metrics."""
        batch = stack_batches(batches, bc_weights)
        metrics = self._critic_step(batch, batches)
        self.done += 1
        if (self.learners[0].updates + self.done) % self.config.policy_delay == 0:
            actor = self._actor_step(batch, torch.tensor(bc_weights, dtype=batch.reward.dtype))
            metrics = [{**m, **a} for m, a in zip(metrics, actor, strict=True)]
            self._soft_updates()
            self.actor_updates += 1
        return metrics

    def _critic_step(self, batch: StackedBatch, batches: list[TensorBatch]) -> list[dict[str, float]]:
        c = self.config
        with torch.no_grad():
            next_action = policy_forward(self.policy_template, self.policy_target, batch.next_vector,
                                         batch.next_maps)
            # Each agent's smoothing noise from its own generator, drawn as TD3 draws it.
            noise = _pad_stack([torch.randn(b.action.shape, generator=t.generator, dtype=next_action.dtype)
                                for b, t in zip(batches, self.learners, strict=True)], next_action.shape[1])
            noise = (noise * c.target_noise).clamp(-c.target_noise_clip, c.target_noise_clip)
            next_action = torch.clamp(next_action + noise, -1.0, 1.0)
            q1_next, q2_next = critic_forward(self.critic_template, self.critic_target, batch.next_vector,
                                              batch.next_maps, next_action)
            target = batch.reward + c.discount * (1.0 - batch.terminated) * torch.minimum(q1_next, q2_next)
        q1, q2 = critic_forward(self.critic_template, self.critic, batch.vector, batch.maps, batch.action)
        losses = _row_mean((q1 - target) ** 2, batch.rows) + _row_mean((q2 - target) ** 2, batch.rows)
        grads = torch.autograd.grad(losses.sum(), [self.critic[n] for n in self.critic_names])
        self.critic_adam.step(list(grads))
        q = _row_mean(q1.detach(), batch.rows)
        return [{"critic_loss": loss, "q": value}
                for loss, value in zip(losses.detach().tolist(), q.tolist(), strict=True)]

    def _actor_step(self, batch: StackedBatch, bc_weights: torch.Tensor) -> list[dict[str, float]]:
        actions = policy_forward(self.policy_template, self.policy, batch.vector, batch.maps)
        # Gradients through the critic, not for its weights (as TD3._actor_step).
        frozen = {name: value.detach() for name, value in self.critic.items()}
        q1 = critic_q1_forward(self.critic_template, frozen, batch.vector, batch.maps, actions)
        actor_q = _row_mean(q1, batch.rows)
        penalty = _row_mean((actions ** 2).mean(2), batch.rows)
        losses = -actor_q + self.config.action_l2 * penalty
        bc = None
        if batch.bc is not None:
            cloning = batch.bc
            predicted = policy_forward(self.policy_template, self.policy, cloning.vector, cloning.maps)
            squared = ((predicted - cloning.target) ** 2).sum(2)
            bc = (squared * cloning.mask).sum(1) / cloning.mask.sum(1).clamp(min=1.0)
            losses = losses + bc_weights * bc
        grads = torch.autograd.grad(losses.sum(), [self.policy[n] for n in self.policy_names])
        self.policy_adam.step(list(grads))
        columns = {"actor_q": actor_q, "action_l2": penalty, "actor_loss": losses}
        if bc is not None:
            columns["bc_loss"] = bc
        values = {key: value.detach().tolist() for key, value in columns.items()}
        with_bc = (bc_weights > 0).tolist()
        return [{key: v[i] for key, v in values.items() if key != "bc_loss" or with_bc[i]}
                for i in range(len(self.learners))]

    @torch.no_grad()
    def _soft_updates(self) -> None:
        tau = self.config.tau
        for online, target, names in ((self.policy, self.policy_target, self.policy_names),
                                      (self.critic, self.critic_target, self.critic_names)):
            torch._foreach_lerp_([target[n] for n in names], [online[n] for n in names], tau)

    @torch.no_grad()
    def scatter(self) -> None:
        """Write every agent's networks, Adam states and update counters back into its own TD3."""
        for i, learner in enumerate(self.learners):
            for module, stack in ((learner.policy, self.policy), (learner.critic, self.critic),
                                  (learner.policy_target, self.policy_target),
                                  (learner.critic_target, self.critic_target)):
                for name, value in module.named_parameters():
                    value.copy_(stack[name][i])
            if self.actor_updates:  # soft_update copies the online buffers into the targets
                for online, target in ((learner.policy, learner.policy_target),
                                       (learner.critic, learner.critic_target)):
                    for t, o in zip(target.buffers(), online.buffers(), strict=True):
                        t.copy_(o)
            learner.updates += self.done
            learner.actor_updates += self.actor_updates
        learners = self.learners
        self.policy_adam.write_back([t.policy_optimizer for t in learners], [t.policy for t in learners])
        self.critic_adam.write_back([t.critic_optimizer for t in learners], [t.critic for t in learners])
        self.done, self.actor_updates = 0, 0
