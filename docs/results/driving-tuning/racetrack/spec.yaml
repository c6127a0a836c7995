# Tuning, not a result (issue 12): does the racetrack student need the map, and does a cell
# without it fit the 30-minute budget? The racetrack's walls never move, and the car and goal
# positions are in the state vector, so the map adds no information there; it costs most of an
# update and a fifth of a step. N4-vector learns from the vector alone (network.map_encoder=none:
# the simulators skip drawing the map). Both configs are the racetrack grid's cell (the
# driving-racetrack preset, 300 episodes, 16 goals, the live intern) on the tuning seeds only,
# each evaluated on its own 100 goals (eval_seed unset), never the grid's.
# N4-vector-rigid adds the walls as static rigid bodies (simulation.static_bodies=rigid), whose
# contacts differ in the last bits: the same cell, 25% cheaper per step?
#   mtasp experiment run docs/results/driving-tuning/racetrack/spec.yaml --jobs 2
name: driving-tuning-racetrack
preset: driving-racetrack
set:
  - curriculum.episodes=300
  - curriculum.eval_every=25
  - curriculum.eval_episodes=100
  - checkpoint.every=25
  - curriculum.train_intern=true
  - simulation.static_bodies=multibody   # as made: the preset's rigid walls came later
goals_per_episode: 16
seeds: [101, 102]
configs:
  - {name: N4-vector, teachers: 4, set: [network.map_encoder=none]}
  - {name: N4, teachers: 4}
  # N4-vector with the walls as static rigid bodies (the preset's now): a cell under 30 CPU minutes?
  - {name: N4-vector-rigid, teachers: 4, set: [network.map_encoder=none, simulation.static_bodies=rigid]}
