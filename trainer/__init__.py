"""The MT-ASP trainer: the trials' datalog endpoint, the learner, weights, metrics and goals.

Run it with ``python -m mtasp.app.trainer --run-dir RUN --run-id ID --port 9004 --model-registry URL``
(``RUN/config.yaml`` holds the run's config). The logic is :class:`mtasp.run.core.TrainerCore`;
this package wires it to the Cogment datalog and model registry.
"""
