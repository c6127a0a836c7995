# Tuning, not a result (issue 12): does the student learn more, and does N matter more, with more
# student updates per episode? The block grid's student gets 100 updates per episode for about
# 4,000 of its own environment steps (an update-to-data ratio near 0.025, TD3's usual is 1); here it
# gets 400, whatever N, the same budget axis the grid holds equal. Only the tuning seeds (101, 102),
# each evaluated on its own 100 goals (eval_seed unset: derived from the seed, never the grid's
# eval_seed), so nothing is tuned on the grid's seeds or goals. No intern: R1 is the question.
#   mtasp experiment run docs/results/driving-tuning/block/spec.yaml --jobs 2
# The pilot (docs/results/driving-pilot/block: N4 at seed 101, 100 updates) is this spec's
# N4-u100 at seed 101, on the same evaluation goals.
# N4-u100-vector (added after the others ran) asks the issue's other lever: what does the map
# add on block? It is N4-u100 learning from the state vector alone (network.map_encoder=none).
# N1-u100-vector was added once N4-u100-vector's seed 101 had run: does N matter without the map?
name: driving-tuning-block
preset: driving-block
set:
  - curriculum.episodes=300
  - curriculum.eval_every=25
  - curriculum.eval_episodes=100
  - checkpoint.every=25
goals_per_episode: 16
seeds: [101, 102]
configs:
  - {name: N4-u400, teachers: 4, set: [curriculum.student_updates_per_episode=400]}
  - {name: N1-u400, teachers: 1, set: [curriculum.student_updates_per_episode=400]}
  - {name: N4-u100, teachers: 4}
  - {name: N1-u100, teachers: 1}
  - {name: N4-u100-vector, teachers: 4, set: [network.map_encoder=none]}
  - {name: N1-u100-vector, teachers: 1, set: [network.map_encoder=none]}
