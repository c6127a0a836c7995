# FetchReach as in the paper's Figure 5b: 4 teachers, 4 goals each per episode.
task: fetch-reach
seed: 0
curriculum:
  n_teachers: 4
  goals_per_teacher: 4
  episodes: 300
  eval_every: 10
  eval_episodes: 20
  teacher_steps: 50
  student_steps: 50
launcher:
  trials_in_flight: 8
