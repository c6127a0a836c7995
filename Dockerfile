# One image for every MT-ASP Python service: environment, actors, trainer, launcher (and intern).
# The Cogment orchestrator and model registry come from the official cogment/cogment image
# (see docker-compose.yaml). Build: docker compose build  (or: docker build -t mtasp .)
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    # Services bind every interface inside the container (loopback is the default elsewhere).
    MTASP_BIND_HOST=0.0.0.0 \
    # Writable homes for any uid (compose may run the services as the host user, MTASP_USER).
    HOME=/tmp \
    MPLCONFIGDIR=/tmp/matplotlib

WORKDIR /app

# Dependencies first, so that editing the code does not reinstall them: the same hash-checked
# lock files as `make setup` (docs/install.md). The lock's torch is the CPU build (torch==X+cpu),
# which the PyTorch CPU index serves (PyPI's torch pulls the CUDA libraries, gigabytes this image
# has no use for). Then the Cogment SDK without its stale dependency pins.
COPY requirements.lock requirements-cogment.lock ./
RUN pip install --require-hashes --extra-index-url https://download.pytorch.org/whl/cpu -r requirements.lock \
    && pip install --require-hashes --no-deps --ignore-requires-python -r requirements-cogment.lock

# The project, installed in place; the Cogment spec is generated at build time.
COPY . .
RUN pip install --no-deps --no-build-isolation -e . \
    && python -m mtasp.spec.build \
    && python -m mtasp.spec.build --check

# No default service: docker-compose.yaml gives each container its command.
CMD ["mtasp", "--help"]
