"""A training run's state and outputs: the trainer's core logic, its checkpoint and resume,
the goal dataset, the metrics tables and the plots of a run folder."""
