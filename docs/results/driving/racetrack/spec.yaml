# Driving racetrack, the paper's R1-R3 on its own environment (issue 12): the grid of
#   mtasp experiment run docs/results/driving/racetrack/spec.yaml --jobs 2
# Every config gets the same base (the driving-racetrack preset: horizons 266 / 400 from the oracle,
# discount 0.995), N * m = 16 goals per episode, 100 student (and intern) updates per episode and
# 25 teacher updates per goal whatever N, 300 episodes, and the same 100 evaluation goals (eval_seed:
# a seed namespace of its own, the same for every config and seed, never a training stream).
# Fixed before the grid from the pilot on tuning seed 101 (docs/results/driving-pilot): nothing
# was tuned on these seeds or on the evaluation goals. The runner completes whole seeds first.
# 300 episodes as on block (one budget for both tasks, a 40-50 CPU-minute cell): the pilot's
# racetrack student was at 0.24 by then (random 0.10), so this grid may well show little learning.
name: driving-racetrack
preset: driving-racetrack
set:
  - curriculum.episodes=300
  - curriculum.eval_every=25
  - curriculum.eval_episodes=100
  - curriculum.eval_seed=20261215
  - checkpoint.every=25          # a killed cell loses at most 25 episodes
  - simulation.static_bodies=multibody   # as made: the preset's rigid walls came later
goals_per_episode: 16
seeds: [1, 2, 3, 4, 5]
tuning_seeds: [101, 102]
configs:
  - {name: N1, teachers: 1, set: [curriculum.train_intern=true]}
  - {name: N2, teachers: 2, set: [curriculum.train_intern=true]}
  - {name: N4, teachers: 4, set: [curriculum.train_intern=true]}
  - {name: no-curriculum, baseline: no_curriculum}
  - {name: random-policy, baseline: random_policy}
  - {name: oracle, baseline: oracle}     # the ceiling: A* over the map + pure pursuit (mtasp.tasks.oracle)
  - {name: N1-offline, offline_from: N1}
  - {name: N4-offline, offline_from: N4}
