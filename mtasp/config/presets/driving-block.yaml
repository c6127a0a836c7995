# The driving simulator's block task (Figure 3a): 4 teachers; the occupancy map goes through the pooled encoder.
# Horizons come from the reachability oracle on 200 evaluation goals (benchmarks/driving_oracle.py,
# docs/results/driving-oracle.json; docs/driving.md "Horizons"), not from a guess.
task: driving-block
seed: 0
td3:
  # The teacher's only reward comes at its last step: worth discount^(teacher_steps - 1) at its
  # first action. 0.995^199 = 0.37 (1/e: an effective horizon of 200 steps = the teacher phase);
  # 0.98 made it 0.018 and 0.99 (the authors') 0.14. The student's +5 at step 300 is still worth 1.1.
  discount: 0.995
curriculum:
  n_teachers: 4
  goals_per_teacher: 4
  # The pilot on tuning seed 101 (docs/results/driving-pilot) learned nothing for 125 episodes, then
  # 0.56 of 100 random goals by 300; 300 episodes are a 20-30 CPU-minute cell (the grid's setting).
  episodes: 300
  # Evaluations on 100 goals (the issue's minimum for paired comparisons), every 25 episodes: each
  # costs up to 100 x 300 student steps, so every 10 would double a run's environment steps.
  eval_every: 25
  eval_episodes: 100
  # 2/3 of the student's horizon, the authors' ratio (251 / 376). A teacher goal is reachable by
  # construction in teacher_steps (replaying the teacher's actions from s0 is bitwise exact), and
  # 200 steps (6.7 s, up to about 25 m) let the teacher's goals cover the 22 m arena.
  teacher_steps: 200
  # The oracle reaches 94.5% of 200 random goals in 300 steps (87.5% in the authors' 251) and a
  # random policy 4.5%; 100 steps (the old value) gave the oracle 18.5%.
  student_steps: 300
network:
  # The paper's input: the state vector and the occupancy map (here through the pooled encoder).
  # Learners that see the vector alone (map_encoder: none) did far better in the 5-seed block grid
  # (N4 +0.27 [0.19, 0.35] at episode 300, in half the CPU time; docs/results/driving-vector). The map
  # stays the default because it is the method under test; driving-block-vector is the stronger
  # learner.
  map_encoder: pooled
launcher:
  trials_in_flight: 8
checkpoint:
  # A checkpoint keeps up to buffer_tail (100k) transitions of each of the 6 buffers, up to 290 MB
  # each with the maps. Rewritten whole at every episode it took 3.2 of 9 CPU s per block episode;
  # in segments, a save writes what was added since (109 MB, 0.6 s against 1.8 GB, 45 s:
  # benchmarks/checkpoint.py). Every 25 episodes, with the evaluations, keeps even that negligible.
  every: 25
