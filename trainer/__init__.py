"""The MT-ASP trainer: the trials' datalog endpoint, the learner, weights, metrics and goals.

Run it with ``python -m trainer --run-dir RUN --run-id ID --port 9004 --model-registry URL``
(``RUN/config.yaml`` holds the run's config). The logic is :class:`mtasp.training.TrainerCore`;
this package wires it to the Cogment datalog and model registry.
"""
