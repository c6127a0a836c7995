# FetchReach as in the paper's Figure 5b: 4 teachers, 4 goals each per episode.
task: fetch-reach
seed: 0
curriculum:
  n_teachers: 4
  goals_per_teacher: 4
  episodes: 300
  eval_every: 10
  eval_episodes: 20
  # 5 teacher steps: the goal box is +/-15 cm, 3 full-speed steps from the start. With 50, 91% of
  # the goals of a 30-episode pilot (tuning seed 101) fell outside it and the student stalled at
  # 10% success; with 5, 0-7% were invalid and the student reached 83% by episode 30.
  teacher_steps: 5
  student_steps: 50
launcher:
  trials_in_flight: 8
