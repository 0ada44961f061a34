# The windfarm-apc image: every farm service (router, plant, farm controller, turbine agents,
# TSO API, telemetry) runs from it with a different command (see docker-compose.yml).
#
#   make images        # a Debian base from debootstrap, then this file on it (deploy/build-images.sh)
#
# Where python:3.11-slim can be pulled, from the repository root (BASE_IMAGE's default):
#   docker build -f deploy/Dockerfile -t windfarm-apc:0.1.0 .
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

# PIP_CERT: a CA bundle inside the base image for pip to trust (the Debian base carries the
# building machine's); empty: pip's own.
ARG PIP_CERT=
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    VIRTUAL_ENV=/opt/venv \
    PATH=/opt/venv/bin:$PATH

# The packages first, from the lock with their hashes (deploy/requirements.lock: the runtime
# dependencies at the versions of requirements-test.lock, and the build backend): this layer
# is rebuilt only when the lock changes.
COPY deploy/requirements.lock /tmp/requirements.lock
RUN python3.11 -m venv /opt/venv \
    && if [ -z "$PIP_CERT" ]; then unset PIP_CERT; fi \
    && pip install --require-hashes -r /tmp/requirements.lock \
    && rm /tmp/requirements.lock

WORKDIR /opt/windfarm-apc

# Then the project itself, without resolving again (not .venv, tests or results).
COPY pyproject.toml README.md ./
COPY windfarm_apc ./windfarm_apc
COPY services ./services
COPY scenarios ./scenarios
RUN pip install --no-deps --no-build-isolation . && rm -rf build *.egg-info

# Run as an unprivileged user; the services need no write access to the code. The working
# directory stays here so scenario paths such as scenarios/paper-case1-ti0.yaml resolve.
RUN useradd --system --create-home --uid 10001 windfarm \
    && mkdir -p /var/lib/windfarm-apc /runs /etc/windfarm-apc/certs \
    && chown windfarm /var/lib/windfarm-apc /runs
# (a new named volume takes the ownership of the folder it is mounted on: the service writes)
USER windfarm

# Zenoh settings come from the mounted config file (deploy/zenoh/client-secure.json5).
ENV WINDFARM_APC_ZENOH_CONFIG_FILE=/etc/windfarm-apc/zenoh/client.json5

# The compose file gives each container its command; this default just lists the tools.
CMD ["python", "-m", "windfarm_apc.tools.cli", "--help"]

# (make images removes the earlier builds this label names once a new one is tagged)
LABEL org.opencontainers.image.title=windfarm-apc
