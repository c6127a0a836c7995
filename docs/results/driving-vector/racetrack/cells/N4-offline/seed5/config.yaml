task: driving-racetrack
seed: 5
torch_threads: 1
stack_updates: true
lockstep_rollouts: true
device: cpu
td3:
  batch_size: 256
  discount: 0.995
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
  - 64
  - 64
  map_encoder: none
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
  mode: none
  n_teachers: 4
  goals_per_teacher: 4
  episodes: 300
  student_step_budget: 0
  eval_every: 25
  eval_episodes: 100
  eval_seed: 20261215
  alpha: 1.0
  beta: null
  gamma: 2.0
  teacher_steps: 266
  student_steps: 400
  bc_weight: 0.05
  bc_mode: demonstration
  demo_batch_size: 64
  demos_in_rl: true
  student_updates_per_episode: 100
  teacher_updates_per_goal: 25
  train_intern: false
simulation:
  static_bodies: rigid
launcher:
  trials_in_flight: 8
  trial_timeout_s: 300.0
  publish_timeout_s: 300.0
  max_inactivity_s: 60
  connect_timeout_s: 10.0
  trial_retries: 5
  retry_backoff_s: 1.0
  intern_join_timeout_s: 2.0
  wait_for_intern_s: 0.0
services:
  orchestrator: ''
  model_registry: ''
  environment: ''
  actors: ''
  datalog: ''
  semantics: embedded
  cogment: ''
  discover: false
  directory: ''
  environment_workers: 2
  actor_workers: 2
  startup_timeout_s: 60.0
  stop_timeout_s: 60.0
  restarts: 3
checkpoint:
  every: 25
  buffer_tail: 100000
  store_versions: true
  keep_last_versions: 0
  keep_every_version: 0
offline:
  goals: /work/main/runs/experiments/driving-vector-racetrack/N4/seed5/goals.jsonl
tracking:
  backend: none
  project: mtasp
  wandb_mode: auto
  mlflow_uri: ''
figures:
  every: 1
  recent_goals: 200
