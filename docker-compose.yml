# The SPOTT loop, one container per host, each running `spott-node ROLE`
# (controller/node.py; `spott-node --help` lists every SPOTT_* variable).
#
#   docker compose up --build --abort-on-container-exit
#
# runs the demo: planner-head makes the keys in the shared `keys` volume and runs
# `mpiexec harmonic-planner` with rank 0 on itself and one slave on each worker
# (reached over ssh); the controller drives the robot through the radio link to the
# goal, prints its summary in the logs and exits, which stops the rest.
# (`--exit-code-from controller` instead of `--abort-on-container-exit` also passes
# on the controller's exit status.)  That stops the rest when any container exits,
# a lost worker too; to see the job heal itself, run it in the background:
#
#   docker compose up --build -d && docker compose logs -f controller
#
# A killed or stopped worker ends the MPI job; planner-head's supervisor starts it
# again on the workers that answer, and one that comes back joins at the next start.
# The restart policies below bring back a part that exits with an error.
#
# More workers: `docker compose up --build --abort-on-container-exit --scale planner-worker=3`.
# planner-head finds them all through the DNS name `planner-worker`.
# `docker compose down -v` also removes the keys; without -v the next run reuses them.
#
# tests/test_compose.py checks this file against controller/node.py.
# SPOTT_MAP and SPOTT_WORLD left empty: the bundled demo floor and world
# (harmonic_mpi/data/); a file of your own goes in with a volume and its path here.

# Every service builds the one image: compose v1 creates planner-worker before
# planner-head (depends_on), and a service with an image but no build is pulled,
# from a registry that has no spott.
x-image: &image
  build: .
  image: spott:latest

x-health: &health
  interval: 3s
  timeout: 10s
  retries: 20
  start_period: 120s

services:
  planner-head:
    <<: *image
    command: spott-node planner-head
    hostname: planner-head
    init: true
    # its supervisor heals the MPI job; should it give up (no worker answers for
    # a minute), docker starts the head again, with docker's own back-off
    restart: on-failure:3
    volumes:
      - keys:/keys
    environment:
      SPOTT_KEYS: "/keys"
      SPOTT_MAP: ""
      SPOTT_WORKERS: "planner-worker"
      SPOTT_MIN_WORKERS: "1"
      SPOTT_WAIT: "120"
      SPOTT_LAUNCHER: "ssh"
      SPOTT_LAUNCHER_EXEC: ""
      SPOTT_IFACE: ""
    expose:
      - "5555/tcp"
    healthcheck:
      <<: *health
      test: ["CMD", "spott-node", "health", "planner-head"]
    depends_on:
      planner-worker:
        condition: service_started

  # Scalable: no container_name, no hostname, no host ports.
  planner-worker:
    <<: *image
    command: spott-node planner-worker
    init: true
    restart: on-failure
    volumes:
      - keys:/keys
    environment:
      SPOTT_KEYS: "/keys"
      SPOTT_WAIT: "120"
    expose:
      - "22/tcp"
    healthcheck:
      <<: *health
      test: ["CMD", "spott-node", "health", "planner-worker"]
    # `scale`, not deploy.replicas: docker compose (v2) and docker-compose 1.29 (v1,
    # without --compatibility) both read it
    scale: 2

  robot:
    <<: *image
    command: spott-node robot
    init: true
    restart: "no"                     # the simulated world: a restart would teleport it
    volumes:
      - keys:/keys
    environment:
      SPOTT_KEYS: "/keys"
      SPOTT_WAIT: "120"
      SPOTT_WORLD: ""
      SPOTT_START: "1 6 0"
    expose:
      - "7000/udp"
    healthcheck:
      <<: *health
      test: ["CMD", "spott-node", "health", "robot"]

  radio-link:
    <<: *image
    command: spott-node radio-link
    init: true
    restart: on-failure
    volumes:
      - keys:/keys
    environment:
      SPOTT_KEYS: "/keys"
      SPOTT_WAIT: "120"
      SPOTT_ROBOT: "robot"
      SPOTT_LOSS: "0"
      SPOTT_LATENCY: "0.005"
    expose:
      - "7001/udp"
    healthcheck:
      <<: *health
      test: ["CMD", "spott-node", "health", "radio-link"]
    depends_on:
      robot:
        condition: service_healthy

  # Serves nothing, so no healthcheck; the demo ends when it exits.
  controller:
    <<: *image
    command: spott-node controller
    init: true
    restart: "no"                     # its exit ends the demo
    volumes:
      - keys:/keys
    environment:
      SPOTT_KEYS: "/keys"
      SPOTT_WAIT: "120"
      SPOTT_MAP: ""
      SPOTT_GOAL: "18 3"
      SPOTT_PLANNER: "planner-head"
      SPOTT_LINK: "radio-link"
      SPOTT_TIMEOUT: "180"
      SPOTT_JSON: ""
    depends_on:
      planner-head:
        condition: service_healthy
      radio-link:
        condition: service_healthy

volumes:
  keys:
