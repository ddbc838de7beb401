# The swarm image: one image for the launcher, the world, the target and the agents.
# docker-compose.yml runs each of them in its own container around a Zenoh router.
#
#   docker build -t swarm-emulator .
#   docker run --rm swarm-emulator swarm scenarios
#
# The entry point (docker/entrypoint.py) takes the program first -- swarm, world, target or agent --
# waits for the router given with --connect and, for a process of a run, for the run directory the
# launcher makes (--run-dir), then runs `python -m <program> ARGS`.
FROM python:3.11-slim

# The Python Zenoh bindings at the router image's version (docker-compose.yml passes the same one).
ARG ZENOH_VERSION=1.10.2

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /opt/swarm
COPY pyproject.toml README.md ./
COPY swarm ./swarm
COPY agent ./agent
COPY world ./world
COPY target ./target
RUN pip install . "eclipse-zenoh==${ZENOH_VERSION}"

COPY docker/entrypoint.py /usr/local/bin/swarm-entrypoint
# Runs go to /runs, a volume shared by every container of a run; a new named volume takes this
# directory's owner, so the unprivileged user can write there.
RUN useradd --create-home --uid 1000 swarm \
    && mkdir /runs && chown swarm:swarm /runs
USER swarm
WORKDIR /runs
VOLUME /runs

ENTRYPOINT ["python", "/usr/local/bin/swarm-entrypoint"]
CMD ["swarm", "--help"]
