# Driving racetrack without the map (issue 12): the racetrack grid of docs/results/driving/racetrack/
# spec.yaml with learners that see the state vector (and goal) alone (network.map_encoder=none) and
# the preset's walls as static rigid bodies (simulation.static_bodies=rigid, a step 1.25x cheaper),
# everything else the same: the driving-racetrack preset (horizons 266 / 400), N * m = 16 goals, 100
# student (and intern) updates per episode, 25 teacher updates per goal, 300 episodes, the same 5
# seeds and the same 100 evaluation turns (eval_seed), so every cell pairs with the map grid's cell
# of the same config and seed (`experiment report --against map=...`).
# Fixed from the tuning seeds only (docs/results/driving-tuning/racetrack: N4 without the map at
# seed 101 ended at 0.29 with multibody walls, 0.28 with rigid ones, against the pooled map's 0.24
# in the pilot), before any cell here ran.
#   mtasp experiment run docs/results/driving-vector/racetrack/spec.yaml --jobs 2     # resumable
name: driving-vector-racetrack
preset: driving-racetrack
set:
  - curriculum.episodes=300
  - curriculum.eval_every=25
  - curriculum.eval_episodes=100
  - curriculum.eval_seed=20261215
  - checkpoint.every=25          # a killed cell loses at most 25 episodes
  - network.map_encoder=none
  - simulation.static_bodies=rigid   # the preset's own, stated: the map grid ran multibody
goals_per_episode: 16
seeds: [1, 2, 3, 4, 5]
tuning_seeds: [101, 102]
configs:
  - {name: N1, teachers: 1, set: [curriculum.train_intern=true]}
  - {name: N2, teachers: 2, set: [curriculum.train_intern=true]}
  - {name: N4, teachers: 4, set: [curriculum.train_intern=true]}
  - {name: no-curriculum, baseline: no_curriculum}
  - {name: random-policy, baseline: random_policy}
  - {name: oracle, baseline: oracle}
  - {name: N1-offline, offline_from: N1}
  - {name: N4-offline, offline_from: N4}
