# Driving block without the map (issue 12): the block grid of docs/results/driving/block/spec.yaml
# with learners that see the state vector (and goal) alone (network.map_encoder=none), everything
# else the same: the driving-block preset, N * m = 16 goals, 100 student (and intern) updates per
# episode, 25 teacher updates per goal, 300 episodes, the same 5 seeds and the same 100 evaluation
# goals (eval_seed), so every cell pairs with the map grid's cell of the same config and seed.
# Fixed from the tuning seeds only (docs/results/driving-tuning/: block N4 at seed 101 ended at
# 0.68 without the map against 0.45 with it, in half the CPU time), before any cell here ran.
#   mtasp experiment run docs/results/driving-vector/block/spec.yaml --jobs 2     # resumable
name: driving-vector-block
preset: driving-block
set:
  - curriculum.episodes=300
  - curriculum.eval_every=25
  - curriculum.eval_episodes=100
  - curriculum.eval_seed=20261215
  - checkpoint.every=25          # a killed cell loses at most 25 episodes
  - network.map_encoder=none
goals_per_episode: 16
seeds: [1, 2, 3, 4, 5]
tuning_seeds: [101, 102]
configs:
  - {name: N1, teachers: 1, set: [curriculum.train_intern=true]}
  - {name: N2, teachers: 2, set: [curriculum.train_intern=true]}
  - {name: N4, teachers: 4, set: [curriculum.train_intern=true]}
  - {name: no-curriculum, baseline: no_curriculum}
  - {name: random-policy, baseline: random_policy}   # the floor and the ceiling do not read the map
  - {name: oracle, baseline: oracle}                 # (the map grid's rows, rerun to stand beside these)
  - {name: N1-offline, offline_from: N1}
  - {name: N4-offline, offline_from: N4}
