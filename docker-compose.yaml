# MT-ASP training run, one container per process (see docs/docker.md).
#
#   docker compose up --build --exit-code-from launcher
#
# runs a training run (the preset fetch-reach-quick, changed by docker/run.yaml) into
# ./runs/compose, and stops everything when the launcher ends (its exit status is the
# command's). Opt-in profiles: `intern` (a live intern attached to the run) and `tensorboard`
# (http://127.0.0.1:6006). Settings, from the environment or a .env file:
#   MTASP_RUN       run name: folder under the runs folder, and run id (default compose)
#   MTASP_PRESET    the config preset (default fetch-reach-quick; mtasp/config/presets/)
#   MTASP_CONFIG    changes to the preset, a YAML file (default docker/run.yaml)
#   MTASP_RUNS_DIR  host folder of the runs (default ./runs)
#   MTASP_USER      uid:gid our services run as (default 10001:0, the image's non-root user);
#                   MTASP_USER=$(id -u):$(id -g) lets them write a host runs folder you own
#   MTASP_RESUME    1: continue the run MTASP_RUN after a crash or a stop (docker compose up
#                   again; the trainer resumes from its checkpoint, as mtasp train --resume)
#
# Needs Docker Engine 20.10+ and Docker Compose v2.3.3+ (the top-level `name:`); no feature of
# Engine 25 (healthcheck start_interval) is used. See docs/docker.md.
#
# Ports: orchestrator 9000 (lifecycle and client actors), model registry 9002, environment
# 9001, actors 9003, trainer (the trials' datalog) 9004. Nothing is published on the host
# except TensorBoard's port, on loopback.

name: mtasp

x-cogment: &cogment
  image: cogment/cogment:v2.22.0
  init: true
  restart: "no"
  environment:
    COGMENT_LOG_LEVEL: info

x-mtasp: &mtasp
  image: mtasp:latest
  build: .
  init: true
  restart: "no"
  user: ${MTASP_USER:-10001:0}

# No start_interval (Docker Engine 25+): during start_period a failing check does not count,
# so a service is seen healthy at the first check (up to `interval`) after it is ready.
x-grpc-health: &grpc-health
  interval: 5s
  timeout: 5s
  retries: 3
  start_period: 120s

services:
  orchestrator:
    <<: *cogment
    command:
      - services
      - orchestrator
      - --lifecycle_port=9000
      - --actor_port=9000
      - --status_file=/run/cogment/orchestrator.status
    tmpfs:
      - /run/cogment
    healthcheck:
      # The official readiness protocol: the status file's last character is R while serving.
      test: ["CMD-SHELL", "tail -c 1 /run/cogment/orchestrator.status | grep -qx R"]
      <<: *grpc-health

  model-registry:
    <<: *cogment
    command:
      - services
      - model_registry
      - --port=9002
      - --archive_dir=/data/model_registry
    volumes:
      - model-registry:/data/model_registry
    healthcheck:
      test: ["CMD", "bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/9002"]
      <<: *grpc-health

  environment:
    <<: *mtasp
    command: ["python", "-P", "-m", "mtasp.app.environment", "--port", "9001", "--workers", "2"]
    healthcheck:
      # A grpc.health.v1 Check (docker/healthcheck.py): SERVING once the service serves.
      test: ["CMD", "python", "docker/healthcheck.py", "127.0.0.1:9001"]
      <<: *grpc-health

  actors:
    <<: *mtasp
    command:
      - python
      - -P  # the working directory shadows no module (docs/crash-safety.md)
      - -m
      - mtasp.app.actors
      - --port
      - "9003"
      - --workers
      - "2"
      - --model-registry
      - grpc://model-registry:9002
    depends_on:
      model-registry:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "docker/healthcheck.py", "127.0.0.1:9003"]
      <<: *grpc-health

  trainer:
    <<: *mtasp
    # prepare_run.py writes the run folder's config.yaml and run.json as `mtasp train` does
    # (the preset, then the config file), then execs the trainer, which reads them.
    command:
      - python
      - docker/prepare_run.py
      - --preset
      - ${MTASP_PRESET:-fetch-reach-quick}
      - --config
      - /config/run.yaml
      - --run-dir
      - /runs/${MTASP_RUN:-compose}
      - --run-id
      - ${MTASP_RUN:-compose}
      - --
      - python
      - -P  # the working directory shadows no module (docs/crash-safety.md)
      - -m
      - mtasp.app.trainer
      - --run-dir
      - /runs/${MTASP_RUN:-compose}
      - --run-id
      - ${MTASP_RUN:-compose}
      - --port
      - "9004"
      - --model-registry
      - grpc://model-registry:9002
    environment:
      MTASP_RESUME: ${MTASP_RESUME:-0}  # 1: prepare_run.py checks the run folder and adds --resume
    volumes:
      - ${MTASP_RUNS_DIR:-./runs}:/runs
      - ${MTASP_CONFIG:-./docker/run.yaml}:/config/run.yaml:ro
    depends_on:
      model-registry:
        condition: service_healthy
    # On stop the trainer drains the trials still streaming, then writes its checkpoint and plot.
    stop_grace_period: 120s
    healthcheck:
      test: ["CMD", "python", "docker/healthcheck.py", "127.0.0.1:9004"]
      <<: *grpc-health

  launcher:
    <<: *mtasp
    # The launcher of `mtasp train`, on its own: runs Algorithm 1 as trials against the services
    # above, reading the run folder's config.yaml; the run ends when it exits (status 0: done).
    command:
      - python
      - -P  # the working directory shadows no module (docs/crash-safety.md)
      - -m
      - mtasp.app.orchestrator
      - --run-dir
      - /runs/${MTASP_RUN:-compose}
      - --run-id
      - ${MTASP_RUN:-compose}
      - --orchestrator
      - grpc://orchestrator:9000
      - --model-registry
      - grpc://model-registry:9002
      - --environment
      - grpc://environment:9001
      - --actors
      - grpc://actors:9003
      - --datalog
      - grpc://trainer:9004
      - --no-progress
    volumes:
      - ${MTASP_RUNS_DIR:-./runs}:/runs
    depends_on:
      orchestrator:
        condition: service_healthy
      model-registry:
        condition: service_healthy
      environment:
        condition: service_healthy
      actors:
        condition: service_healthy
      trainer:
        condition: service_healthy
    # Stopped like a Ctrl-C: it terminates the trials in flight and writes launcher_stats.json.
    stop_signal: SIGINT
    stop_grace_period: 30s

  intern:
    <<: *mtasp
    profiles: [intern]
    # A live intern: a Cogment client actor that joins the run's trials and learns from the
    # teachers' goals; it writes /runs/RUN/intern/ (docs/interns.md).
    command:
      - mtasp
      - intern
      - --run
      - /runs/${MTASP_RUN:-compose}
      - --orchestrator
      - grpc://orchestrator:9000
      - --model-registry
      - grpc://model-registry:9002
    volumes:
      - ${MTASP_RUNS_DIR:-./runs}:/runs
    depends_on:
      orchestrator:
        condition: service_healthy
      trainer:
        condition: service_healthy
    stop_signal: SIGINT  # detached like a Ctrl-C

  tensorboard:
    <<: *mtasp
    profiles: [tensorboard]
    command: ["tensorboard", "--logdir", "/runs", "--bind_all", "--port", "6006"]
    volumes:
      - ${MTASP_RUNS_DIR:-./runs}:/runs:ro
    ports:
      - 127.0.0.1:6006:6006

volumes:
  # The model registry's archive of stored versions (published ones live in its memory only).
  model-registry:
