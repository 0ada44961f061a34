# The windfarm-apc image: every farm service (plant, farm controller, turbine agents) runs from
# it with a different command (see docker-compose.yml). Build from the repository root:
#   docker build -f deploy/Dockerfile -t windfarm-apc .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /opt/windfarm-apc

# Only what the package needs (not .venv, tests or results).
COPY pyproject.toml README.md ./
COPY windfarm_apc ./windfarm_apc
COPY services ./services
COPY scenarios ./scenarios
RUN pip install . && rm -rf build *.egg-info

# Run as an unprivileged user; the services need no write access to the code. The working
# directory stays here so scenario paths such as scenarios/paper-case1-ti0.yaml resolve.
RUN useradd --system --create-home --uid 10001 windfarm \
    && mkdir -p /var/lib/windfarm-apc /runs \
    && chown windfarm /var/lib/windfarm-apc /runs
# (a new named volume takes the ownership of the folder it is mounted on: the service writes)
USER windfarm

# Zenoh settings come from the mounted config file (deploy/zenoh/client.json5).
ENV WINDFARM_APC_ZENOH_CONFIG_FILE=/etc/windfarm-apc/zenoh/client.json5

# The compose file gives each container its command; this default just lists the tools.
CMD ["python", "-m", "windfarm_apc.tools.cli", "--help"]
