"""The MT-ASP algorithm's configuration: TD3, networks, replay buffers, curriculum, and the run.

Defaults are tuned for FetchReach on a CPU; see ``docs/learning.md`` for where they differ
from the paper's authors' settings and why. Build one with
``load_config(MTASPConfig, "run.yaml", ["td3.batch_size=128"])`` or
``from_dict(MTASPConfig, {...})``; record it with ``save_config``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import ClassVar, Literal

from mtasp.config.base import ConfigBase, Range

_DEVICE = re.compile(r"^(cpu|mps|cuda(:\d+)?)$")
BIG = 10**9  # the ceiling of counts that have no natural one: far beyond any run, short of overflow


@dataclass(frozen=True)
class TD3Config(ConfigBase):
    """TD3 (Fujimoto et al., 2018) hyper-parameters, shared by every agent."""

    batch_size: int = 256
    """Minibatch size drawn from an agent's own replay buffer for each update."""
    discount: float = 0.98
    """RL discount factor of the TD target (called gamma in TD3; the paper's gamma is a reward)."""
    tau: float = 0.05
    """Soft target update rate: target <- tau * online + (1 - tau) * target after each actor update."""
    actor_lr: float = 1e-3
    """Adam learning rate of every PolicyNet."""
    critic_lr: float = 1e-3
    """Adam learning rate of every CriticNet."""
    policy_delay: int = 2
    """Critic updates per actor (and target) update."""
    target_noise: float = 0.2
    """Std of the target policy smoothing noise, as a fraction of the action half-range."""
    target_noise_clip: float = 0.5
    """Clip of the target policy smoothing noise, as a fraction of the action half-range."""
    exploration_sigma: float = 0.2
    """Std of the Gaussian exploration noise actors add, as a fraction of the action half-range."""
    action_l2: float = 0.05
    """Weight of the mean squared normalised (post-tanh) action in the actor loss, against
    saturation at the bounds (the HER baselines' ``action_l2``; they use 1.0 with Q-values
    about 50x larger than MT-ASP's, whose returns are at most beta)."""

    RANGES: ClassVar[dict[str, Range]] = {
        "batch_size": Range(1, 1_000_000), "discount": Range(0, 1, high_open=True),
        "tau": Range(0, 1, low_open=True), "actor_lr": Range(0, 1, low_open=True),
        "critic_lr": Range(0, 1, low_open=True), "policy_delay": Range(1, 1000),
        "target_noise": Range(0, 10), "target_noise_clip": Range(0, 10), "exploration_sigma": Range(0, 10),
        "action_l2": Range(0, 1000),
    }


@dataclass(frozen=True)
class NetworkConfig(ConfigBase):
    """PolicyNet / CriticNet architecture (``mtasp.learning.networks``)."""

    hidden_sizes: tuple[int, ...] = (64, 64)
    """Widths of the MLP torso of every PolicyNet and CriticNet (64-64 as the RL Zoo's FetchReach
    settings; ~3x the updates/s of 256-256 on a CPU)."""
    map_encoder: Literal["pooled", "cnn", "none"] = "pooled"
    """Occupancy-map encoder: "pooled" (block max-pool, then linear or small convs; fast on a CPU),
    "cnn" (the authors' style of full-resolution strided CNN, kept for comparison), or "none": the
    networks see the vector (and goal) alone, as on a vector task, and the buffers keep no maps;
    the in-process loop's simulators then skip drawing the map (through Cogment it is still sent)."""
    map_pool: int = 5
    """Block size of the "pooled" encoder's max-pool (75x75 -> 15x15 with 5)."""
    map_channels: tuple[int, ...] = ()
    """Channels of the map encoder's 3x3 conv layers: for "pooled", none (a linear layer on the
    flattened pooled map) or a few (the last one has stride 2); for "cnn", each has stride 2."""
    map_features: int = 64
    """Width of the map encoder's output, concatenated to the vector inputs."""
    normalize_inputs: bool = True
    """Standardise vector inputs with running mean/std statistics (stored with the weights)."""
    normalize_clip: float = 5.0
    """Clip of the standardised vector inputs."""

    RANGES: ClassVar[dict[str, Range]] = {
        "hidden_sizes": Range(1, 65536), "map_pool": Range(1, 75), "map_channels": Range(1, 4096),
        "map_features": Range(1, 65536), "normalize_clip": Range(0, 1e6, low_open=True),
    }

    def validate(self) -> None:
        if not self.hidden_sizes:
            self.fail("hidden_sizes", "must be a non-empty list of positive widths, got []")
        if self.map_encoder == "cnn" and not self.map_channels:
            self.fail("map_channels", "the \"cnn\" encoder needs at least one conv layer")
        if self.map_encoder == "none" and self.map_channels:
            self.fail("map_channels",
                      f"the \"none\" encoder has no conv layers, got {list(self.map_channels)}")


@dataclass(frozen=True)
class BufferConfig(ConfigBase):
    """Replay buffers (``mtasp.learning.replay``): one per agent, plus the demonstrations."""

    capacity: int = 1_000_000
    """Transitions each agent's buffer holds before the oldest are overwritten."""
    demo_capacity: int = 1_000_000
    """Transitions the student's separate demonstration buffer holds."""
    hindsight: Literal["none", "final", "future"] = "future"
    """Hindsight relabelling of the student's and intern's own attempts (not in the paper; a
    documented deviation): "final" adds a failed attempt relabelled with its final achieved goal,
    "future" adds ``hindsight_goals`` copies of every step relabelled with goals achieved later
    in the attempt (HER); "none" is the paper's setting."""
    hindsight_goals: int = 4
    """Relabelled copies per transition with ``hindsight="future"``."""

    RANGES: ClassVar[dict[str, Range]] = {
        "capacity": Range(1, BIG), "demo_capacity": Range(1, BIG), "hindsight_goals": Range(1, 1000),
    }


@dataclass(frozen=True)
class CurriculumConfig(ConfigBase):
    """Algorithm 1: who sets the goals, the rewards, the BC loss, and the update budget."""

    mode: Literal["teachers", "none"] = "teachers"
    """"teachers": MT-ASP (``n_teachers`` = 1 is ASP); "none": the no-curriculum baseline, where
    the student attempts random goals and no teacher plays."""
    n_teachers: int = 1
    """N, the number of teachers."""
    goals_per_teacher: int = 4
    """m, goals each teacher sets per episode; keep N * m fixed when comparing N."""
    episodes: int = 100
    """Episodes of Algorithm 1 (each: N * m rollouts, then the updates)."""
    student_step_budget: int = 0
    """Stop early, after the episode in which the student's environment steps reach this many
    (0: no budget; run every episode). Comparisons at equal student experience use it."""
    eval_every: int = 5
    """Evaluate the student (and intern) on random goals every this many episodes."""
    eval_episodes: int = 20
    """Random-goal evaluation episodes per evaluation; success rate = successes / this."""
    eval_seed: int | None = None
    """The seed of the evaluation start states and goals, in a seed namespace of its own that no
    training stream draws from: runs that differ in ``seed`` (or anything else) but share it are
    evaluated on the very same goals (paired comparisons). None: derived from ``seed``."""
    alpha: float = 1.0
    """Teacher reward magnitude: -alpha when the student reaches a valid goal, +alpha when not."""
    beta: float | None = None
    """Student reward on reaching the goal (R_S); None uses the task's ``success_reward``."""
    gamma: float = 2.0
    """Teacher penalty for an invalid goal (-gamma); must exceed alpha."""
    teacher_steps: int = 5
    """Length of a teacher phase (the teacher has no stop action, as in the paper). 5 suits
    FetchReach, whose goal box is +/-15 cm (3 full-speed steps): with 50 steps most early goals
    land outside it. The authors' driving teacher drove 251 steps."""
    student_steps: int = 50
    """Step limit of a student (or intern, or evaluation) phase; it ends early on success."""
    bc_weight: float = 0.05
    """beta_BC, weight of the student's behaviour-cloning loss (0 turns it off)."""
    bc_mode: Literal["demonstration", "teacher_policy"] = "demonstration"
    """"demonstration": BC on the teacher's recorded actions relabelled with its goal;
    "teacher_policy": the authors' form, the teacher's current actor on the student's states."""
    demo_batch_size: int = 64
    """Demonstration minibatch per student update (BC loss, and RL loss with ``demos_in_rl``)."""
    demos_in_rl: bool = True
    """Also train the student's critic and actor on the relabelled demonstrations."""
    student_updates_per_episode: int = 100
    """Student (and intern) updates per episode, whatever N (the authors' count grew with N)."""
    teacher_updates_per_goal: int = 25
    """Updates of teacher k per goal it set in the episode (m * this per teacher)."""
    train_intern: bool = False
    """Also run and train the intern: the student's architecture and RL loss, no BC, no demos."""

    RANGES: ClassVar[dict[str, Range]] = {
        "n_teachers": Range(1, 1024), "goals_per_teacher": Range(1, 100_000), "episodes": Range(1, BIG),
        "student_step_budget": Range(0, 10**15), "eval_every": Range(1, BIG), "eval_episodes": Range(1, BIG),
        "alpha": Range(0, 1e6, low_open=True), "beta": Range(0, 1e6, low_open=True),
        "gamma": Range(0, 1e6, low_open=True), "teacher_steps": Range(1, 1_000_000),
        "student_steps": Range(1, 1_000_000), "bc_weight": Range(0, 1e6),
        "demo_batch_size": Range(1, 1_000_000),
        "student_updates_per_episode": Range(0, BIG), "teacher_updates_per_goal": Range(0, BIG),
        "eval_seed": Range(0, 2**32 - 1),
    }

    def validate(self) -> None:
        if self.gamma <= self.alpha:
            self.fail("gamma", f"must be greater than alpha ({self.alpha}), got {self.gamma}")


@dataclass(frozen=True)
class SimulationConfig(ConfigBase):
    """Settings of the run's simulators that change what they simulate, so every simulator of a run
    takes them: the in-process loop's, the environment service's, the live intern's and
    ``mtasp eval``'s (:func:`simulation_options`)."""

    static_bodies: Literal["multibody", "rigid"] = "multibody"
    """Driving tasks: how PyBullet holds the ground, walls and obstacles
    (``DrivingConfig.static_bodies``). "multibody", the default, is what every driving cell committed
    before this option ran; "rigid" (static rigid bodies) makes a racetrack step about 25% cheaper,
    and its wall contacts differ in the last bits, so a run made with one does not replay with the other."""


def simulation_options(simulation: SimulationConfig) -> dict[str, str]:
    """The task constructor options ``simulation`` gives: none at the defaults, so a default run
    builds its tasks exactly as before the settings existed. (A function, not a method, so that a
    :class:`~mtasp.config.base.ReadTracker` sees the fields it reads.)"""
    return {} if simulation.static_bodies == "multibody" else {"static_bodies": simulation.static_bodies}


@dataclass(frozen=True)
class MTASPConfig(ConfigBase):
    """One MT-ASP run: the task, the seed, and every algorithm setting."""

    task: str = "fetch-reach"
    """A task of the task catalog (``mtasp.tasks.TASK_NAMES``)."""
    seed: int = 0
    """Seeds numpy, torch, the task's start states, evaluation goals and every agent's exploration
    noise, each through its own named stream (``mtasp.seeding``)."""
    torch_threads: int = 1
    """torch intra-op threads for the learner (1 is fastest for these small nets when cores are
    shared; see benchmarks/updates.py)."""
    stack_updates: bool = True
    """Update the agents that share an architecture (the N teachers; the student and the intern) as
    one batched computation (``mtasp.learning.stacked``): the same updates, to float rounding, at a
    fraction of the per-call overhead (benchmarks/updates.py). False updates them one by one."""
    lockstep_rollouts: bool = True
    """In the in-process loop (``mtasp local``), step an episode's N * m rollouts together, each on its
    own simulator, with one batched forward pass per role per step (``mtasp.learning.rollouts``):
    the same rollouts, to float rounding, as one after another (False)."""
    device: str = "cpu"
    """torch device of the learner's networks ("cpu", "cuda", ...); actors always use the CPU."""
    td3: TD3Config = field(default_factory=TD3Config)
    """TD3 hyper-parameters."""
    network: NetworkConfig = field(default_factory=NetworkConfig)
    """Network architecture."""
    buffer: BufferConfig = field(default_factory=BufferConfig)
    """Replay buffers."""
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    """Algorithm 1 settings."""
    simulation: SimulationConfig = field(default_factory=SimulationConfig)
    """What the task's simulators simulate (driving: how the static bodies are held)."""

    RANGES: ClassVar[dict[str, Range]] = {
        # 2**32 - 1: the largest seed every library the run seeds takes (numpy, torch, gymnasium).
        "seed": Range(0, 2**32 - 1), "torch_threads": Range(1, 1024),
    }

    def validate(self) -> None:
        if not self.task:
            self.fail("task", "must name a task of the catalog")
        if not _DEVICE.match(self.device):
            self.fail("device", f"expected a torch device such as cpu, cuda or cuda:1, got {self.device!r}")
        from mtasp.tasks.catalog import DRIVING_TASKS  # lazily: the catalog's package imports Gymnasium

        if self.simulation.static_bodies != "multibody" and self.task not in DRIVING_TASKS:
            self.fail("simulation.static_bodies", f"only driving tasks have static bodies to choose; "
                                                  f"task '{self.task}' takes \"multibody\"")
