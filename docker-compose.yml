# The swarm as containers: a Zenoh router, the launcher, the world, the target and one container
# per agent of paper-case1 (3 agents), on the project's private network, nothing published to the
# host.  Every swarm container connects to the router with --connect tcp/router:7447; the run
# directory is on the shared volume `runs`.
#
#   docker compose up --build            (or docker-compose up --build)
#
# The launcher (`swarm run --external`) makes the run directory and starts no process: it waits for
# the liveliness tokens of the world, the target and the agents, which wait for the router and for
# the run directory (docker/entrypoint.py), then sends the start epoch, runs for the scenario's
# duration, sends stop and records everything in /runs/<run>/manifest.json.  When the launcher has
# exited (the others exit with it; the router stays up) stop with Ctrl-C or `docker compose down`.
# Take the run out with
#
#   docker compose cp launcher:/runs/paper-case1 ./runs/paper-case1
#
# A run directory is never overwritten: run again under another name (SWARM_RUN=second docker
# compose up) or drop the volume first (docker compose down -v).  Containers share the host's
# clock, which the shared start epoch needs; on several hosts, synchronise their clocks (NTP/PTP).
# Don't use --abort-on-container-exit: the agents end first and it would stop the launcher while
# it is still collecting the run.

x-swarm: &swarm
  image: swarm-emulator:latest
  build:
    context: .
    args:
      ZENOH_VERSION: ${ZENOH_VERSION:-1.10.2}
  volumes:
    - runs:/runs
  depends_on:
    - router
  stop_grace_period: 15s

services:
  router:
    image: eclipse/zenoh:${ZENOH_VERSION:-1.10.2}
    # Listen inside the compose network only; no multicast scouting, no REST plugin.
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting", "--rest-http-port", "none"]
    init: true

  launcher:
    <<: *swarm
    command: ["swarm", "run", "paper-case1", "--external", "--connect", "tcp/router:7447",
              "--out", "/runs/${SWARM_RUN:-paper-case1}"]

  world:
    <<: *swarm
    command: ["world", "--run-dir", "/runs/${SWARM_RUN:-paper-case1}", "--connect", "tcp/router:7447"]

  target:
    <<: *swarm
    command: ["target", "--run-dir", "/runs/${SWARM_RUN:-paper-case1}", "--connect", "tcp/router:7447"]

  agent-1:
    <<: *swarm
    command: ["agent", "--run-dir", "/runs/${SWARM_RUN:-paper-case1}", "--id", "1", "--connect", "tcp/router:7447"]

  agent-2:
    <<: *swarm
    command: ["agent", "--run-dir", "/runs/${SWARM_RUN:-paper-case1}", "--id", "2", "--connect", "tcp/router:7447"]

  agent-3:
    <<: *swarm
    command: ["agent", "--run-dir", "/runs/${SWARM_RUN:-paper-case1}", "--id", "3", "--connect", "tcp/router:7447"]

volumes:
  runs:
