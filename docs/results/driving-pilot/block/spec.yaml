# A pilot on a tuning seed (issue 12): does the student learn on driving-block within 300 episodes,
# and what does a cell cost? Not a result: one seed outside any reported grid's, no intern.
#   mtasp experiment run docs/results/driving-pilot/block/spec.yaml
name: driving-pilot-block
preset: driving-block
set:
  - curriculum.episodes=300
goals_per_episode: 16
seeds: [101]
configs:
  - {name: N4, teachers: 4}
