"""What travels between the ranks: the master's commands (the tags: ``tags``), buffer
sizes, the polling intervals, and the set-up exchange (one pickled broadcast per
round: a ``RoundSetup``, an ``Exit`` or a ``Ping``; see docs/mpi.md)."""
from __future__ import annotations

import pickle
from dataclasses import dataclass

import numpy as np

from .guard import wait

# the master's commands, int64 [cmd, x, y, level] on TAG_CMD
CMD_GRADIENT, CMD_STOP, CMD_END, CMD_PATCH, CMD_SNAPSHOT = 1, 2, 3, 4, 5
# sizes
PATCH_DOUBLES = 20              # a 3x3 patch of m and of lev, then sweeps and residual
STATUS_BYTES = 256              # a slave's set-up report: host name, then error text
HOST_BYTES = 64
# a slave's last word on one level (zeros for the levels it does not hold): the
# balance's rate is over the loop (cells relaxed per kernel second), ``cells`` the
# relaxing cells its part held at the end; every field a float64, so a record
# travels as float64 (``final_buffer``)
FINAL_LEVEL = np.dtype([("sweeps", "f8"), ("residual", "f8"), ("converged", "f8"), ("omega", "f8"),
                        ("done_seconds", "f8"), ("halo_seconds", "f8"), ("coarse_seconds", "f8"),
                        ("rate", "f8"), ("moves", "f8"), ("migrate_seconds", "f8"), ("cells", "f8")])


def final_record(levels: int) -> np.dtype:
    """A slave's last word: its heartbeats sent, its seconds in the sweep loop, and a
    ``FINAL_LEVEL`` for each level of the round."""
    return np.dtype([("beats", "f8"), ("loop_seconds", "f8"), ("levels", FINAL_LEVEL, (levels,))])


def final_buffer(records: np.ndarray) -> np.ndarray:
    """The float64 view of contiguous records, as MPI sends and receives them."""
    return records.view(np.float64)

# waiting
POLL = 0.002                    # the master's polling sleep (s)
# a slave waiting for its neighbours (halo, reduction) polls at full speed for
# SLAVE_SPIN s, then sleeps SLAVE_POLL s between polls: a host that is busy or held
# to a CPU share (balance) then spends its share relaxing, not spinning
SLAVE_SPIN, SLAVE_POLL = 2e-4, 5e-5
# A round's set-up is a chain of handshakes (configuration, blocks, status, go), each
# polled on both sides: at POLL they cost a service restart ~50 ms of sleeps before the
# slaves relaxed (measured, 512² windows under mpiexec -n 3); the set-up is short.
SETUP_POLL = 1e-4
PATCH_POLL = 1e-4               # rank 0's sleep while a patch is on its way, if oversubscribed
HEART_SLOTS = 4                 # heartbeats a slave may have in flight
HEART_INTERVAL = 0.25           # s between a slave's heartbeats (and a tenth of the timeout)
SETUP_TIMEOUT = 300.0           # slaves wait this long for the master's first word


@dataclass(frozen=True)
class Exit:
    """Every slave leaves with ``code`` (rank 0 says why: ``error``, if any)."""
    code: int
    error: str | None = None


@dataclass(frozen=True)
class Calibrate:
    """Every slave measures its rate (``balance.calibrate``) and gathers it to rank 0."""
    seconds: float


@dataclass(frozen=True)
class Ping:
    """Between the service's rounds: rank 0 is alive, wait on."""


def send_config(comm, message, timeout: float):
    """Pickled broadcast of a set-up message (set-up only, never in the loop),
    non-blocking so that a rank waiting for it can give up."""
    data = np.frombuffer(pickle.dumps(message), dtype=np.uint8)
    size = np.array([data.size], dtype=np.int64)
    wait([comm.Ibcast(size, root=0)], timeout, "configuration size", sleep=SETUP_POLL)
    wait([comm.Ibcast(data.copy(), root=0)], timeout, "configuration", sleep=SETUP_POLL)


def recv_config(comm, timeout: float):
    size = np.zeros(1, dtype=np.int64)
    wait([comm.Ibcast(size, root=0)], timeout, "lost rank 0 (no configuration)", sleep=POLL)
    data = np.empty(int(size[0]), dtype=np.uint8)
    wait([comm.Ibcast(data, root=0)], timeout, "lost rank 0 (no configuration)", sleep=SETUP_POLL)
    return pickle.loads(data.tobytes())
