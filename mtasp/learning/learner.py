"""The MT-ASP learner: N teachers, the student, and (optionally) the intern, fed by rollouts.

The same object serves the in-process loop (``mtasp.learning.loop``) and the distributed
trainer: both hand it :class:`~mtasp.trial.rollout.Rollout` records (:meth:`MTASPLearner.observe`),
call :meth:`MTASPLearner.update` once per episode (Algorithm 1, lines 8-11), and publish
:meth:`MTASPLearner.policy_bytes` to the actors.

Update budget per episode (fixing the authors' confound that the student's count grew
with N): the student and the intern get ``student_updates_per_episode`` updates whatever
N; teacher k gets ``goals_per_teacher * teacher_updates_per_goal``. An agent starts
updating once its buffer holds a minibatch.
"""

from __future__ import annotations

import json
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import torch

from mtasp.config.algorithm import MTASPConfig
from mtasp.config.base import from_dict, read_file, save_config, to_dict
from mtasp.learning import weights
from mtasp.learning.agents import Agent, concat, future_hindsight, goal_transitions, teacher_transitions
from mtasp.learning.allocator import keep_freed_memory
from mtasp.learning.networks import ActionScaler, network_spec
from mtasp.learning.policy import policy_metadata
from mtasp.learning.replay import ReplayBuffer, Transitions, transition_fields
from mtasp.learning.rewards import RewardTable, SuccessFn, make_success_fn
from mtasp.learning.stacked import StackedTD3
from mtasp.learning.td3 import TensorBatch
from mtasp.roles import ROLES, teacher_name
from mtasp.seeding import seed_sequence
from mtasp.tasks.base import TaskSpec
from mtasp.trial.rollout import Phase, Rollout, without_maps


def stack_groups(agents: dict[str, Agent], plan: dict[str, int]) -> list[list[str]]:
    """The agents of ``plan``, grouped into those that can be updated as one stacked computation.

    One group shares the networks' architecture (teachers apart from the goal-conditioned
    student and intern), the update count, and the phase of the policy delay (an intern
    that started later may be one critic step off the student). Groups come in ``plan``'s
    order, so every teacher is updated before the student reads them (its BC targets).
    """
    groups: dict[tuple, list[str]] = {}
    for name, count in plan.items():
        td3 = agents[name].td3
        key = (agents[name].goal_conditioned, count, td3.updates % td3.config.policy_delay)
        groups.setdefault(key, []).append(name)
    return list(groups.values())


class MTASPLearner:
    """Every agent's TD3 learner and replay buffer, and the rules that turn rollouts into transitions.

    ``success_fn`` is the task's vectorised ``is_success``; by default it is taken from a
    task built by name (``mtasp.learning.rewards.make_success_fn``).
    """

    def __init__(self, spec: TaskSpec, config: MTASPConfig, seed: int | None = None,
                 success_fn: SuccessFn | None = None) -> None:
        # With map_encoder "none" the learner sees the task as a vector task (networks, buffers).
        self.spec, self.config = network_spec(spec, config.network), config
        self.seed = config.seed if seed is None else seed
        # One thread per learner by default: these networks are too small for intra-op
        # parallelism to pay off on shared cores (benchmarks/updates.py).
        torch.set_num_threads(config.torch_threads)
        keep_freed_memory()  # batched activations would page-fault on every update (allocator.py)
        torch.manual_seed(self.seed)  # network initialisation
        # The learner's own stream: before, SeedSequence(seed).spawn(3)[0] was the very stream
        # the in-process loop played from (its spawn(2)[0]), so hindsight replayed its draws.
        streams = seed_sequence(self.seed, "learner").spawn(3)
        self.rng = np.random.default_rng(streams[0])
        self.rewards = RewardTable.from_config(config.curriculum, spec)
        self.scaler = ActionScaler(spec)
        self._success_fn = success_fn
        self.agents = self._build_agents(streams[1])
        self.demos = ReplayBuffer(transition_fields(self.spec, True, self.agents["student"].block),
                                  config.buffer.demo_capacity, np.random.default_rng(streams[2]))
        self.counters: Counter[str] = Counter()

    def _build_agents(self, seeds: np.random.SeedSequence) -> dict[str, Agent]:
        c = self.config.curriculum
        roles = [(teacher_name(k), "teacher") for k in range(c.n_teachers if c.mode == "teachers" else 0)]
        roles += [("student", "student")] + ([("intern", "intern")] if c.train_intern else [])
        agents = {}
        for (name, role), child in zip(roles, seeds.spawn(len(roles)), strict=True):
            generator = torch.Generator().manual_seed(int(child.generate_state(1)[0]))
            agents[name] = Agent(name, role, self.spec, self.config, np.random.default_rng(child), generator)
        return agents

    @property
    def success_fn(self) -> SuccessFn:
        if self._success_fn is None:
            self._success_fn = make_success_fn(self.spec)
        return self._success_fn

    @property
    def agent_names(self) -> tuple[str, ...]:
        return tuple(self.agents)

    # ------------------------------------------------------------------ observe

    def observe(self, rollout: Rollout) -> None:
        """Store everything ``rollout`` teaches, with every reward derived from it."""
        if self.spec.occupancy_map is None:
            rollout = without_maps(rollout)  # a map task learned as a vector task keeps no maps
        k = rollout.teacher_index
        pool = self.agents["student"].pool_phase_maps  # every agent pools alike (one network config)
        if rollout.teacher is not None and k >= 0:
            reward = self.rewards.teacher(rollout.goal_valid, rollout.student_success)
            pooled = pool(rollout.teacher)
            teacher = teacher_transitions(rollout.teacher, reward, self.scaler, k, pooled)
            self.agents[teacher_name(k)].add(teacher)
            if rollout.goal_valid:
                # The demonstration: the teacher's own actions from s0 to g, relabelled with g.
                demo = goal_transitions(rollout.teacher, rollout.goal, self.success_fn, self.rewards,
                                        self.scaler, k, pooled)
                self.demos.add(self.agents["student"].stored_form(demo))
        for name, phase in (("student", rollout.student), ("intern", rollout.intern)):
            if phase is not None and name in self.agents:
                self.agents[name].add(self._attempt_transitions(phase, rollout, pool(phase)))
        self._count(rollout)

    def _attempt_transitions(self, phase: Phase, rollout: Rollout, pooled: np.ndarray | None) -> Transitions:
        """A student's (or intern's) attempt, plus its hindsight relabellings if enabled."""
        b = self.config.buffer
        goal = rollout.goal if phase.desired_goal is None else phase.desired_goal
        args = (self.success_fn, self.rewards, self.scaler, rollout.teacher_index)
        batches = [goal_transitions(phase, goal, *args, pooled)]
        failed = not bool(self.success_fn(phase.achieved_goals[-1], goal))
        if b.hindsight == "final" and failed:
            batches.append(goal_transitions(phase, phase.achieved_goals[-1], *args, pooled))
        elif b.hindsight == "future":
            batches.append(future_hindsight(phase, *args, copies=b.hindsight_goals, rng=self.rng,
                                            pooled_maps=pooled))
        return concat(batches)

    def _count(self, rollout: Rollout) -> None:
        c = self.counters
        c["rollouts"] += 1
        c["goals_valid" if rollout.goal_valid else "goals_invalid"] += 1
        for role in ROLES:
            phase = getattr(rollout, role)
            if phase is not None:
                c[f"{role}_env_steps"] += phase.steps
        c["student_successes"] += int(rollout.student_success)
        c["intern_successes"] += int(rollout.intern_success)

    # ------------------------------------------------------------------ update

    def update(self) -> dict[str, float]:
        """One episode's worth of updates for every agent; the mean metrics, per agent.

        Agents that can share one batched computation (``config.stack_updates``; see
        :func:`stack_groups`) are updated together, the others one by one; the results
        are the same either way, to float rounding.
        """
        plan = self._update_plan()
        groups = stack_groups(self.agents, plan) if self.config.stack_updates else [[n] for n in plan]
        metrics: dict[str, float] = {}
        for names in groups:
            totals = self._stacked_updates(names, plan[names[0]]) if len(names) > 1 else {
                names[0]: self._agent_updates(names[0], plan[names[0]])}
            for name, values in totals.items():
                if values:
                    self.agents[name].version += 1
                    self.counters[f"{name}_updates"] += len(values["critic_loss"])
                    metrics.update({f"{name}/{key}": float(np.mean(v)) for key, v in values.items()})
        return metrics

    def _update_plan(self) -> dict[str, int]:
        """Updates due this episode, per agent that can sample a minibatch (teachers first)."""
        c = self.config.curriculum
        plan = {name: c.goals_per_teacher * c.teacher_updates_per_goal
                for name, agent in self.agents.items() if agent.role == "teacher"}
        plan.update({name: c.student_updates_per_episode for name, a in self.agents.items()
                     if a.role != "teacher"})
        size = self.config.td3.batch_size
        # The buffers do not grow during the updates: an agent that cannot sample now never will.
        return {name: count for name, count in plan.items()
                if count and len(self.agents[name].buffer) >= size}

    def _planned_minibatch(self, agent: Agent) -> TensorBatch:
        """The next minibatch of an agent :meth:`_update_plan` found ready (so there is one)."""
        batch = self.minibatch(agent)
        if batch is None:
            raise RuntimeError(f"{agent.name}'s buffer emptied during its updates")
        return batch

    def _bc_weight(self, agent: Agent) -> float:
        return self.config.curriculum.bc_weight if agent.role == "student" else 0.0

    def _agent_updates(self, name: str, count: int) -> dict[str, list[float]]:
        agent, totals = self.agents[name], defaultdict(list)
        for _ in range(count):
            metrics = agent.td3.update(self._planned_minibatch(agent), self._bc_weight(agent))
            for key, value in metrics.items():
                totals[key].append(value)
        return totals

    def _stacked_updates(self, names: list[str], count: int) -> dict[str, dict[str, list[float]]]:
        agents = [self.agents[name] for name in names]
        stacked = StackedTD3([agent.td3 for agent in agents])
        bc_weights = [self._bc_weight(agent) for agent in agents]
        totals: dict[str, dict[str, list[float]]] = {name: defaultdict(list) for name in names}
        for _ in range(count):
            results = stacked.update([self._planned_minibatch(agent) for agent in agents], bc_weights)
            for name, result in zip(names, results, strict=True):
                for key, value in result.items():
                    totals[name][key].append(value)
        stacked.scatter()
        return totals

    def minibatch(self, agent: Agent) -> TensorBatch | None:
        """The next minibatch of ``agent`` (None until its buffer holds one)."""
        size = self.config.td3.batch_size
        if len(agent.buffer) < size:
            return None
        own = agent.buffer.sample(size)
        if agent.role != "student":
            return agent.to_batch(own)
        return self._student_batch(agent, own)

    def _student_batch(self, student: Agent, own: Transitions) -> TensorBatch:
        """The student's own minibatch, plus demonstrations for the RL loss and the BC term."""
        c = self.config.curriculum
        demos = self.demos.sample(c.demo_batch_size) if len(self.demos) else None
        batch = student.to_batch(concat([own, demos]) if demos is not None and c.demos_in_rl else own)
        if c.bc_weight <= 0.0:
            return batch
        if c.bc_mode == "demonstration" and demos is not None and c.demos_in_rl:
            size = len(own["action"])  # the demonstrations are the RL batch's last rows
            batch.bc_vector = batch.vector[size:]
            batch.bc_maps = None if batch.maps is None else batch.maps[size:]
            batch.bc_target = batch.action[size:]
            batch.bc_mask = torch.ones(len(batch.action) - size, device=student.device)
        elif c.bc_mode == "demonstration" and demos is not None:
            batch.bc_vector = student.vector_input(demos["vector"], demos["goal"])
            batch.bc_maps = student.map_inputs(demos, ("map",), demos["goal"])[0]
            batch.bc_target = torch.from_numpy(demos["action"]).to(student.device)
            batch.bc_mask = torch.ones(len(demos["action"]), device=student.device)
        elif c.bc_mode == "teacher_policy":
            self._teacher_policy_targets(student, own, batch)
        return batch

    @torch.no_grad()
    def _teacher_policy_targets(self, student: Agent, own: Transitions, batch: TensorBatch) -> None:
        """The authors' BC target: the goal's teacher's current actor on the student's states."""
        size = len(own["action"])
        batch.bc_vector = batch.vector[:size]
        batch.bc_maps = None if batch.maps is None else batch.maps[:size]
        target = torch.zeros(size, self.spec.action.size, device=student.device)
        mask = torch.zeros(size, device=student.device)
        for k in np.unique(own["teacher"]):
            if k < 0 or teacher_name(int(k)) not in self.agents:
                continue  # random goals (no curriculum) have no teacher to imitate
            rows = np.flatnonzero(own["teacher"] == k)
            teacher = self.agents[teacher_name(int(k))]
            maps = teacher.map_inputs({k: v[rows] for k, v in own.items()}, ("map",), None)[0]
            target[rows] = teacher.td3.policy(teacher.vector_input(own["vector"][rows], None), maps)
            mask[rows] = 1.0
        batch.bc_target, batch.bc_mask = target, mask

    # ------------------------------------------------------------------ publish, save, load

    def build_optimizers(self) -> None:
        """Build every agent's optimisers now rather than at its first update (:meth:`TD3.optimizers`)."""
        for agent in self.agents.values():
            agent.td3.optimizers()

    def policy_bytes(self, agent: str) -> bytes:
        """The safetensors bytes of ``agent``'s PolicyNet, for ``Policy.load_bytes``."""
        if agent not in self.agents:
            raise KeyError(f"unknown agent '{agent}'; agents: {', '.join(self.agents)}")
        a = self.agents[agent]
        return weights.to_bytes({"policy": a.td3.policy}, policy_metadata(self.spec, a.role, a.version))

    def versions(self) -> dict[str, int]:
        return {name: agent.version for name, agent in self.agents.items()}

    def buffer_sizes(self) -> dict[str, int]:
        return {**{name: len(a.buffer) for name, a in self.agents.items()}, "demonstrations": len(self.demos)}

    def save(self, directory: str | Path) -> Path:
        """Every agent's networks (online and target) as safetensors, plus the config and counters."""
        directory = Path(directory)
        (directory / "weights").mkdir(parents=True, exist_ok=True)
        save_config(self.config, directory / "config.yaml")
        for name, agent in self.agents.items():
            meta = {"kind": "agent", "task": self.spec.name, "role": agent.role,
                    "version": str(agent.version)}
            weights.save_file(directory / "weights" / f"{name.replace('/', '-')}.safetensors",
                              agent.td3.networks(), meta)
        state = {"seed": self.seed, "versions": self.versions(), "counters": dict(self.counters)}
        (directory / "learner.json").write_text(json.dumps(state, indent=2) + "\n")
        return directory

    def load(self, directory: str | Path) -> None:
        """Load weights saved by :meth:`save` (optimisers and buffers are not restored)."""
        directory = Path(directory)
        saved = from_dict(MTASPConfig, read_file(directory / "config.yaml"))
        if to_dict(saved.network) != to_dict(self.config.network) or saved.task != self.config.task:
            raise ValueError(f"{directory}: saved for task '{saved.task}' with network "
                             f"{to_dict(saved.network)}, which does not fit this learner")
        state = json.loads((directory / "learner.json").read_text())
        for name, agent in self.agents.items():
            weights.load_file(directory / "weights" / f"{name.replace('/', '-')}.safetensors",
                              agent.td3.networks())
            agent.version = int(state["versions"].get(name, 0))
        self.counters = Counter(state.get("counters", {}))

