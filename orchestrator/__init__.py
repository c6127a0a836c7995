"""The MT-ASP orchestrator client: the launcher that runs Algorithm 1 as Cogment trials.

Run it with ``python -m mtasp.app.orchestrator --run-dir RUN --run-id ID --orchestrator URL
--model-registry URL --environment URL --actors URL --datalog URL``; ``mtasp train`` does,
after starting the services. (The Cogment orchestrator itself is
``mtasp services orchestrator``.)
"""
