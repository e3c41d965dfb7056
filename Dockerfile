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
# The dependencies first, from pyproject.toml alone: this layer stays cached until
# they change, so a change to the code rebuilds in seconds.
COPY pyproject.toml /app/
RUN python3 -c "import tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; \
print('\n'.join(p['dependencies'] + p['optional-dependencies']['test']))" > /tmp/requirements.txt \
 && python3 -m pip install -r /tmp/requirements.txt \
 && rm /tmp/requirements.txt
COPY . /app
# Installed exactly as README.md's Quick start does.
RUN python3 -m pip install -e ".[test]"
# mpich's wheel puts libmpi.so.12 under pip's data directory (/usr/local/lib here;
# the same with a distribution's python, whose pip installs to /usr/local), which the
# loader's cache does not list until ldconfig: without this mpi4py cannot load it.
RUN python3 -c "import glob, os, sys, sysconfig; \
bases = {sysconfig.get_path('data'), sys.prefix}; \
print('\n'.join(sorted({os.path.dirname(p) for b in bases for p in glob.glob(b + '/lib*/libmpi.so*')})))" \
    > /etc/ld.so.conf.d/spott-mpich.conf \
 && test -s /etc/ld.so.conf.d/spott-mpich.conf \
 && ldconfig \
 && python3 -c "from mpi4py import MPI; MPI.Get_library_version()"
# Compile numba's kernels into the image once (cache=True writes beside the
# sources), so that no container waits for them at start-up: the one-process plan's,
# then the MPI job's, the slaves' multigrid and rank 0's set-up (the office floor is
# solved directly, so the plan compiles no multigrid; without these each container
# compiled them at every start, 55 s before the head was healthy).
RUN harmonic-plan harmonic_mpi/data/office.map --start 3 3 --goal 90 60 --levels 3 --format json > /dev/null \
 && python3 -c "from harmonic_mpi.mpi.slave import warm_slave; \
from harmonic_mpi.mpi.master import warm_setup; warm_slave(); warm_setup('multigrid')"

# controller.node.PORTS: planner, ssh, robot, link.
EXPOSE 5555/tcp 22/tcp 7000/udp 7001/udp

CMD ["spott-node", "--help"]
