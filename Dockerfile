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

# Dependencies first, so that editing the code does not reinstall them. torch comes from the
# PyTorch CPU index (PyPI's torch pulls the CUDA libraries, gigabytes this image has no use for);
# its version is the one pinned in requirements.txt. Then the rest of the pins, then the Cogment
# SDK without its stale dependency pins (as `make setup` does).
COPY requirements.txt ./
RUN pip install --index-url https://download.pytorch.org/whl/cpu "$(grep '^torch==' requirements.txt)" \
    && pip install -r requirements.txt \
    && pip install --no-deps --ignore-requires-python cogment==2.10.1

# The project, installed in place; the Cogment spec is generated at build time.
COPY . .
RUN pip install --no-deps --no-build-isolation -e . \
    && python -m mtasp.spec.build \
    && python -m mtasp.spec.build --check

# No default service: docker-compose.yaml gives each container its command.
CMD ["mtasp", "--help"]
