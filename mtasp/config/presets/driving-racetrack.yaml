# The driving simulator's racetrack task (Figure 3b): 4 teachers, longer phases than the block task.
task: driving-racetrack
seed: 0
curriculum:
  n_teachers: 4
  goals_per_teacher: 4
  episodes: 500
  eval_every: 10
  eval_episodes: 20
  teacher_steps: 150
  student_steps: 150
launcher:
  trials_in_flight: 8
