# The racetrack task as its 5-seed grid without the map ran it: learners on the state vector alone.
# Everything else is driving-racetrack's (horizons, discount, rigid walls, evaluations), with the
# grid's 300 episodes. In the grid (docs/results/driving-vector, seeds 1-5) N4 ended at 0.31
# [0.25, 0.38] of 100 random goals against 0.21 with the map; the costliest cell took 27.3 CPU
# minutes alone on one core (racetrack/lone-cell.json), against 53.2 with the map.
extends: driving-racetrack
curriculum:
  # The grid's budget (driving-racetrack keeps its 500 for longer runs).
  episodes: 300
network:
  # No map encoder, no maps in the replay buffers, and in-process simulators that skip drawing the
  # map (about a fifth of a step). The racetrack's walls never move and the car's and goal's
  # positions are in the vector, so the map tells the learners nothing the vector does not.
  map_encoder: none
