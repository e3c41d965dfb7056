# One image for every SPOTT host: each docker-compose.yml service runs it with its own
# `spott-node ROLE` command (controller/node.py). tests/test_compose.py checks this
# file against the code.
FROM python:3.11-slim-bookworm

# sshd on the planner workers (mpiexec's ssh launcher reaches them), ssh and
# ssh-keygen on the planner head.
RUN apt-get update \
 && apt-get install -y --no-install-recommends openssh-server openssh-client \
 && rm -rf /var/lib/apt/lists/* \
 && mkdir -p /run/sshd

ENV PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app
COPY . /app
# Installed exactly as README.md's Quick start does.
RUN python3 -m pip install -e ".[test]"
# Compile numba's kernels into the image once (cache=True writes beside the
# sources), so that no container waits for them at start-up.
RUN harmonic-plan harmonic_mpi/data/office.map --start 3 3 --goal 90 60 --levels 3 --format json > /dev/null \
 && python3 -c "from harmonic_mpi.mpi.slave import warm_kernels; warm_kernels()"

# controller.node.PORTS: planner, ssh, robot, link.
EXPOSE 5555/tcp 22/tcp 7000/udp 7001/udp

CMD ["spott-node", "--help"]
