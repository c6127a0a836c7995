# The block task as its 5-seed grid without the map ran it: learners on the state vector alone.
# Everything else is driving-block's (horizons, discount, 300 episodes, evaluations). In the grid
# (docs/results/driving-vector, seeds 1-5) N4 ended at 0.64 [0.57, 0.70] of 100 random goals
# against 0.37 with the map, and a cell with its live intern took 17-27 CPU minutes.
extends: driving-block
network:
  # No map encoder, no maps in the replay buffers, and in-process simulators that skip drawing the
  # map (about a fifth of a step). Through Cogment the environment still sends it; the actors
  # ignore it. The car's and goal's positions are in the vector; only block's obstacles are not.
  map_encoder: none
