# A pilot on a tuning seed (issue 12): does the student learn on driving-racetrack within 300 episodes,
# and what does a cell cost? Not a result: one seed outside any reported grid's, no intern.
#   mtasp experiment run docs/results/driving-pilot/racetrack/spec.yaml
name: driving-pilot-racetrack
preset: driving-racetrack
set:
  - curriculum.episodes=300
  - simulation.static_bodies=multibody   # as made: the preset's rigid walls came later
goals_per_episode: 16
seeds: [101]
configs:
  - {name: N4, teachers: 4}
