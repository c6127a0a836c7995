# Changes to the preset (MTASP_PRESET, default fetch-reach-quick) for the run that
# `docker compose up` runs. Any field of mtasp.config.run.RunConfig may be set here; unset
# ones keep the preset's value, then the default. Use another file with
# MTASP_CONFIG=path/to/file.yaml. The services' endpoints are not set here: docker-compose.yaml
# gives them to the launcher (by service name).
#
# For example, a longer run with 4 teachers:
#   curriculum:
#     n_teachers: 4
#     goals_per_teacher: 2
#     episodes: 200
seed: 0
