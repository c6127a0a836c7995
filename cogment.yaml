# The Cogment spec of MT-ASP. `make setup` (python -m mtasp.spec.build)
# generates mtasp/spec/generated/ from this file and protos/; never edit that by hand.
import:
  proto:
    - mtasp.proto

trial:
  config_type: mtasp.TrialConfig

environment:
  config_type: mtasp.EnvConfig

actor_classes:
  - name: teacher
    action:
      space: mtasp.Action
    observation:
      space: mtasp.Observation
    config_type: mtasp.ActorConfig

  - name: student
    action:
      space: mtasp.Action
    observation:
      space: mtasp.Observation
    config_type: mtasp.ActorConfig

  - name: intern
    action:
      space: mtasp.Action
    observation:
      space: mtasp.Observation
    config_type: mtasp.ActorConfig
