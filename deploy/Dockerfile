# The nsb-swarm image: every process of a team (swarm-agent, world-sim, shape-server, swarm).
# Build from the repository's root:   docker build -t nsb-swarm:0.1.0 -f deploy/Dockerfile .
# (or deploy/container-engine.sh image; or `docker-compose up --build` in a compose folder).
# tests/test_deploy.py stages exactly the files COPY'd below and runs the same install.sh in a
# clean virtual environment, so a missing file or a broken install step fails the tests.
# BASE: any Debian bookworm image with python3 and python3-venv (docs/deployment.md builds one
# with debootstrap where no image registry is reachable).
ARG BASE=python:3.11-slim-bookworm
FROM ${BASE}

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLCONFIGDIR=/tmp/matplotlib \
    PATH=/opt/venv/bin:$PATH

WORKDIR /src
COPY pyproject.toml README.md constraints.txt ./
# The dependencies first, in a layer of their own: it depends on pyproject.toml and
# constraints.txt only, so a change of the code rebuilds in seconds.
RUN python3 -m venv /opt/venv && python3 -c "import tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; print('\n'.join(p['dependencies'] + [d for k in ('sim', 'console', 'record', 'deploy') for d in p['optional-dependencies'][k]]))" > /tmp/requirements.txt && /opt/venv/bin/pip install --quiet -c constraints.txt -r /tmp/requirements.txt && rm /tmp/requirements.txt
COPY swarm_agent ./swarm_agent
COPY world_sim ./world_sim
COPY shape_server ./shape_server
COPY deploy/install.sh ./deploy/install.sh
RUN sh deploy/install.sh /opt/venv /src

# An unprivileged user; run directories go to /runs (a bind mount in the compose files, whose
# services run as the mount's owner, SWARM_UID:SWARM_GID, 10001 by default).
RUN useradd --system --uid 10001 --home-dir /runs --create-home swarm
USER swarm
WORKDIR /runs
CMD ["swarm", "--help"]
