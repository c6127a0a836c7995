# A short, real FetchReach run for the README (`make train`): 2 teachers, a few minutes on 2 CPU cores.
task: fetch-reach
seed: 0
td3:
  batch_size: 128
network:
  hidden_sizes: [64, 64]
curriculum:
  n_teachers: 2
  goals_per_teacher: 4
  episodes: 100
  eval_every: 10
  eval_episodes: 20
  teacher_steps: 20
  student_steps: 25
  student_updates_per_episode: 40
  teacher_updates_per_goal: 10
launcher:
  trials_in_flight: 4
