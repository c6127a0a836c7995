# The driving simulator's racetrack task (Figure 3b): 4 teachers, longer phases than the block task.
# Horizons come from the reachability oracle on 200 evaluation goals (benchmarks/driving_oracle.py,
# docs/results/driving-oracle.json; docs/driving.md "Horizons"), not from a guess.
task: driving-racetrack
seed: 0
td3:
  # The teacher's only reward comes at its last step: 0.995^265 = 0.26 at its first action
  # (0.98 made it 0.005, the authors' 0.99 0.07). The student's +5 at step 400 is still worth 0.7.
  discount: 0.995
curriculum:
  n_teachers: 4
  goals_per_teacher: 4
  episodes: 500
  # Evaluations on 100 goals (the issue's minimum for paired comparisons), every 25 episodes.
  eval_every: 25
  eval_episodes: 100
  # 2/3 of the student's horizon, the authors' ratio (251 / 376). 266 steps (8.9 s) reach the far
  # side of the 48 m track either way round; a teacher goal is reachable by construction in
  # teacher_steps (replaying the teacher's actions from s0 is bitwise exact).
  teacher_steps: 266
  # The oracle reaches 87.5% of 200 random goals in 400 steps (83% in the authors' 376, 97% in 450):
  # a car without reverse often has to go round the track. A random policy reaches 10% (from 376 on,
  # mostly goals just ahead of the spawn); the old 150 steps gave the oracle 30%.
  student_steps: 400
simulation:
  # The 76 wall boxes as static rigid bodies, which PyBullet's multibody solver skips: a racetrack
  # step 25% cheaper, with the oracle's 87.5% at 400 steps and the random policy's 7.5% unchanged in
  # kind (docs/results/driving-oracle-rigid.json). Contacts differ in the last bits from "multibody",
  # which the grids made before this option pin to replay.
  static_bodies: rigid
network:
  # The paper's input: the state vector and the occupancy map (here through the pooled encoder).
  # Learners that see the vector alone (map_encoder: none) did better in the 5-seed racetrack grid
  # (N4 +0.10 [0.06, 0.16] at episode 300; docs/results/driving-vector), and a cell costs a third
  # less. The map stays the default because it is the method under test; driving-racetrack-vector
  # is the stronger learner.
  map_encoder: pooled
launcher:
  trials_in_flight: 8
checkpoint:
  # A checkpoint keeps up to buffer_tail (100k) transitions of each of the 6 buffers, up to 290 MB
  # each with the maps. Rewritten whole at every episode it took 3.2 of 9 CPU s per block episode;
  # in segments, a save writes what was added since (109 MB, 0.6 s against 1.8 GB, 45 s:
  # benchmarks/checkpoint.py). Every 25 episodes, with the evaluations, keeps even that negligible.
  every: 25
