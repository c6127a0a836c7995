task: fetch-reach
seed: 0
torch_threads: 1
stack_updates: true
lockstep_rollouts: true
device: cpu
td3:
  batch_size: 8
  discount: 0.98
  tau: 0.05
  actor_lr: 0.001
  critic_lr: 0.001
  policy_delay: 2
  target_noise: 0.2
  target_noise_clip: 0.5
  exploration_sigma: 0.2
  action_l2: 0.05
network:
  hidden_sizes:
  - 8
  - 8
  map_encoder: pooled
  map_pool: 5
  map_channels: []
  map_features: 64
  normalize_inputs: true
  normalize_clip: 5.0
buffer:
  capacity: 1000000
  demo_capacity: 1000000
  hindsight: future
  hindsight_goals: 4
curriculum:
  mode: teachers
  n_teachers: 2
  goals_per_teacher: 1
  episodes: 4
  student_step_budget: 0
  eval_every: 10
  eval_episodes: 20
  eval_seed: null
  alpha: 1.0
  beta: null
  gamma: 2.0
  teacher_steps: 20
  student_steps: 25
  bc_weight: 0.05
  bc_mode: demonstration
  demo_batch_size: 64
  demos_in_rl: true
  student_updates_per_episode: 3
  teacher_updates_per_goal: 2
  train_intern: false
