"""The embedded Cogment orchestrator: a grpc.aio implementation of the official one.

Architecture, outside in:

- ``cli.py`` parses the official flags, serves until SIGINT/SIGTERM and keeps the status file.
- ``lifecycle.py`` (TrialLifecycleSP) and ``client_actors.py`` (ClientActorSP) are the
  services; both call into ``server.Orchestrator``, which holds the trials, runs the
  pre-trial hooks, the garbage collection and the WatchTrials watchers, and shares one gRPC
  channel per address between all trials.
- ``trial.Trial`` is one trial's state machine. Its network handlers are synchronous and run
  to completion on the event loop; sends are queued on per-stream ``streams.Outbox`` writers.
- ``environment_link``, ``actor_link`` and ``datalog_link`` are the ends of the streams to
  the environment, the actors and the datalog; ``routing`` resolves receivers and aggregates
  rewards; ``params`` loads and checks TrialParams; ``prometheus`` holds the Prometheus
  metrics (a run's CSV and TensorBoard metrics are :mod:`mtasp.run.metrics`).

docs/cogment-protocol-notes.md lists where this follows the official sources rather than
the protocol page, and the few places where it deliberately differs.
"""
