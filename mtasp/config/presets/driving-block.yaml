# The driving simulator's block task (Figure 3a): 4 teachers; the occupancy map goes through the pooled encoder.
task: driving-block
seed: 0
curriculum:
  n_teachers: 4
  goals_per_teacher: 4
  episodes: 500
  eval_every: 10
  eval_episodes: 20
  teacher_steps: 100
  student_steps: 100
launcher:
  trials_in_flight: 8
