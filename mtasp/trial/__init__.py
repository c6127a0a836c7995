"""One teacher-student turn, everywhere it appears: the plan of a run's trials, the turn's
state machine, its protobuf codec, the record the trainer rebuilds from samples, and the
trainer's reports of lost trials and finished evaluation rounds."""
