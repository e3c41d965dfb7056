"""A slave rank (ranks 1..P-1): it waits for a round's set-up, receives its blocks
of the levels it holds, relaxes them with the core kernels (every step one sweep
of each unfinished level, coarsest first), reports heartbeats to rank 0, answers
the master's commands between passes, and at the end sends its parts and its
statistics.  In the planner service (``persistent``) it does one round after
another until rank 0 says exit.

Each level has its own communicator among the slaves that hold it, so levels
never mix messages: with ``shared`` every slave holds a part of every level and
sweeps them in turn; with ``split`` each level has its own group of slaves
(``config.assign_groups``)."""
from __future__ import annotations

import math
import os
import signal
import socket
import time
import traceback

import numpy as np

from ..kernels import backend as get_backend
from .config import RoundSetup
from .env import local_ranks, world
from .guard import LostRank, abort, wait
from .level_block import LevelBlock
from .tags import TAG_BALANCE, TAG_CMD, TAG_EARLY, TAG_FINAL, TAG_HEART, TAG_PONG, TAG_REPLY, TAG_SNAP
from .wire import (CMD_END, CMD_PATCH, CMD_SNAPSHOT, CMD_STOP, HEART_INTERVAL, HEART_SLOTS,
                   HOST_BYTES, POLL, SETUP_POLL, SETUP_TIMEOUT, STATUS_BYTES, Calibrate, Exit, Ping,
                   final_buffer, final_record, recv_config)


def _fault(rank: int, when: str, sweep: int = -1):
    """Fault injection for the fault tests: HARMONIC_MPI_FAULT=kind:rank[:sweep], kind
    one of setup (a bad input seen on that rank), die (SIGKILL), hang (stops answering)."""
    parts = os.environ.get("HARMONIC_MPI_FAULT", "").split(":")
    if len(parts) < 2 or not all(p.isdigit() for p in parts[1:]):
        return                                         # unset or malformed: no fault
    kind, r, *at = parts
    if int(r) != rank:
        return
    if kind == "setup" and when == "setup":
        raise ValueError(f"cannot use the map on this host (injected fault on rank {rank})")
    if when == "sweep" and at and int(at[0]) == sweep:
        if kind == "die":
            os.kill(os.getpid(), signal.SIGKILL)
        if kind == "hang":
            time.sleep(3600)


class Slave:
    """A slave rank: its blocks of the levels it holds, heartbeats, the master's commands."""

    def __init__(self, comm, slaves, cfg: RoundSetup):
        from mpi4py import MPI
        self.world, self.cfg, self.job = comm, cfg, cfg.job
        self.timeout = cfg.timeout
        me = comm.Get_rank() - 1
        self.blocks = {}                                # level index -> LevelBlock
        for k, lv in enumerate(cfg.levels):
            inside = me in lv.group
            sub = slaves.Split(0 if inside else MPI.UNDEFINED, me)
            if not inside:
                continue
            # the level's slaves as a Cartesian grid (strips: n x 1); no reordering, so
            # a slave's grid rank is its part number and Decomposition.neighbour holds
            cart = sub.Create_cart(list(lv.decomposition.dims), periods=[False, False],
                                   reorder=False)
            sub.Free()
            self.blocks[k] = LevelBlock(comm, cart, lv, lv.group.index(me), self.timeout, k)
            if cfg.job.solver == "multigrid":
                from ..multigrid.distributed import receive_part
                # oversubscribed, the slaves waiting for the coarse rank must yield its core
                sleep = 1e-4 if local_ranks() > len(os.sched_getaffinity(0)) else 0.0
                self.blocks[k].stepper = receive_part(comm, self.blocks[k], wait, self.timeout, sleep)
        slaves.Free()
        self.heart = np.zeros((HEART_SLOTS, 3))        # steps, gap, done
        self.heart_reqs = [None] * HEART_SLOTS
        self.beats = 0
        self.last_beat = -math.inf
        self.cmd = np.zeros(4, dtype=np.int64)
        self.cmd_req = None
        self.persistent = cfg.job.persistent
        self.ending = False                             # the master asked to end the round
        self.early = []                                 # (requests, buffers) of finished levels

    def prepare(self):
        """The set-up that may fail on this host; reported to the master before any sweep."""
        self.kb = warm_slave(self.job.solver, *self.cfg.levels[0].weights)
        self.cmd_req = self.world.Irecv(self.cmd, source=0, tag=TAG_CMD)

    def free(self):
        for b in self.blocks.values():
            b.comm.Free()

    # -- the loop ------------------------------------------------------------------

    def _beat(self, steps, gap, done):
        """Tell rank 0 we are alive, at most every HEART_INTERVAL s, without waiting
        for it.  Rank 0 takes messages only when it wakes from its polling sleep, and
        while a message to it is pending MPICH holds back this rank's halo messages
        too (measured: ~1 ms per heartbeat), so heartbeats must be rare.  With every
        slot in flight a beat is skipped; the last one (done) always goes."""
        now = time.monotonic()
        if not done and now - self.last_beat < min(HEART_INTERVAL, self.timeout / 10):
            return
        self.last_beat = now
        free = next((k for k, r in enumerate(self.heart_reqs) if r is None or r.Test()), None)
        if free is None:
            if not done:
                return
            wait(self.heart_reqs[:1], self.timeout, "lost rank 0 (heartbeat)")
            free = 0
        self.heart[free] = (steps, gap, float(done))
        self.heart_reqs[free] = self.world.Isend(self.heart[free], dest=0, tag=TAG_HEART)
        self.beats += 1

    def _answer(self):
        self._serve(block=False)

    def _serve(self, block: bool):
        """Answer the master's commands; returns False on STOP."""
        deadline = time.monotonic() + self.timeout
        while True:
            if self.cmd_req.Test():
                cmd, x, y, level = (int(v) for v in self.cmd)
                if cmd == CMD_STOP:
                    return False
                if cmd == CMD_END:
                    self.ending = True
                elif cmd == CMD_PATCH:
                    self.world.Send(self.blocks[level].patch(x, y), dest=0, tag=TAG_REPLY)
                elif cmd == CMD_SNAPSHOT:
                    for a in self.blocks[level].own():
                        self.world.Send(a, dest=0, tag=TAG_SNAP)
                else:
                    self.world.Send(self.blocks[level].gradient(x, y), dest=0, tag=TAG_REPLY)
                self.cmd_req = self.world.Irecv(self.cmd, source=0, tag=TAG_CMD)
                continue
            if not block:
                return True
            if time.monotonic() > deadline:
                raise LostRank("lost rank 0 (no command)")
            time.sleep(POLL)

    def run(self):
        """Every step, one sweep of each unfinished level held, coarsest first
        (multigrid: one cycle of the coarsest unfinished level only, as the
        one-process anytime planner steps, so a coarse level's field is there after
        a few cheap cycles, not when the finest converges); each level checks its
        residual every ``check_every`` of its sweeps and stops when converged or out
        of sweeps.  A level's slaves agree on when it is done (the check is reduced
        over them), so they step the same level in the same step."""
        job = self.job
        mg = job.solver == "multigrid"
        dynamic = job.balance == "dynamic"
        every = 1 if mg else max(1, job.check_every)   # a cycle is costly
        order = [self.blocks[k] for k in sorted(self.blocks, reverse=True)]
        for b in order:
            b.begin(self.kb, job.solver, job.omega)
            b.done = job.max_sweeps <= 0
            if b.done and self.persistent:
                self._send_level(b)
        rank = self.world.Get_rank()
        steps = 0
        t0 = time.perf_counter()
        while not all(b.done for b in order):
            _fault(rank, "sweep", steps)
            stepped = []
            for b in order:
                if not b.done:
                    b.gap = b.sweep(self._answer)
                    stepped.append(b)
                    if mg:
                        break
            steps += 1
            checked, gaps = False, [0.0]
            for b in stepped:
                if b.sweeps % every and b.sweeps < job.max_sweeps:
                    continue
                gaps.append(b.check(b.gap, job, t0, every, stop=self.ending,
                                    balance=dynamic and b.can_move()))
                if b.stepper is not None:
                    b.stepper.observe(b.raw)
                if (b.balance_due or b.move_ready) and not b.done:
                    b.rebalance(t0)
                checked = True
                if b.done and self.persistent:
                    self._send_level(b)
            if checked:
                self._beat(steps, max(gaps), all(b.done for b in order))
        loop_seconds = time.perf_counter() - t0
        for k in sorted(self.blocks):               # the same level order on every rank
            b = self.blocks[k]
            b.final_cells = b.cells
            if b.line_cells:
                b.log_end(t0)
            b.end_move()
            if b.dec is not b.initial:              # the master gathers the layout it made
                b.migrate(b.initial.row_ranges)
            if not b.converged:
                b.residual = b.true_residual()
            b.end()
        self._finish(loop_seconds)

    def _send_level(self, b):
        """A persistent round: the finished level's part goes to the master at once."""
        k = next(k for k, blk in self.blocks.items() if blk is b)
        bufs = (*b.own(), np.array([b.sweeps, b.residual, float(b.converged)]))
        reqs = [self.world.Isend(a, dest=0, tag=TAG_EARLY + 3 * k + i) for i, a in enumerate(bufs)]
        self.early.append((reqs, bufs))

    def _finish(self, loop_seconds):
        from mpi4py import MPI
        reqs = [r for rs, _ in self.early for r in rs]
        for k in range(len(self.cfg.levels)):   # every rank joins every level's gather
            if k in self.blocks:
                m, lev = self.blocks[k].own()
            else:
                m, lev = np.empty(0), np.empty(0, dtype=np.int16)
            reqs += [self.world.Igatherv([m, MPI.DOUBLE], None, root=0),
                     self.world.Igatherv([lev, MPI.SHORT], None, root=0)]
        for k, b in self.blocks.items():            # the balance log: the level's first part
            if b.line_cells and b.part == 0:
                log = b.log_array()
                reqs.append(self.world.Isend(log, dest=0, tag=TAG_BALANCE + 8 * k))
                self.early.append(([], log))
        wait(reqs, self.timeout, "lost rank 0 (field gather)")
        wait([r for r in self.heart_reqs if r is not None], self.timeout, "lost rank 0 (heartbeat)")
        final = np.zeros(1, dtype=final_record(len(self.cfg.levels)))
        final["beats"], final["loop_seconds"] = self.beats, loop_seconds
        for k, b in self.blocks.items():
            coarse = b.stepper.coarse_seconds if b.stepper is not None else 0.0
            if b.stepper is not None:
                from ..multigrid.distributed import write_clock
                write_clock(b.stepper, self.world.Get_rank())
            final["levels"][0, k] = (b.sweeps, b.residual, float(b.converged), b.adapt.omega,
                                     b.done_seconds, b.halo_seconds(), coarse, b.run_rate(),
                                     b.moves, b.migrate_seconds, getattr(b, "final_cells", b.cells))
        self.world.Send(final_buffer(final), dest=0, tag=TAG_FINAL)
        self._serve(block=True)
        self.free()


def warm_slave(solver: str = "multigrid", we: float = 1.0, wd: float = 1.0):
    """Every kernel a slave's rounds of ``solver`` run (``warm_kernels``, and
    multigrid's cycle), loaded or compiled; the numba backend.  The slaves call it
    before their first round, and the image's build calls it once for them all."""
    kb = warm_kernels(we, wd)
    if solver == "multigrid":
        from ..multigrid.distributed import warm
        warm(kb)
    return kb


def warm_kernels(we: float = 1.0, wd: float = 1.0):
    """The numba kernels, with every specialisation the loop uses loaded (or
    compiled), contiguous and strided views alike, so that no rank starts late and
    stalls its neighbours.  Cheap once loaded in this process."""
    kb = get_backend("numba")
    m, lev = np.ones((5, 5)), np.zeros((5, 5), dtype=np.int16)
    links = np.zeros((5, 5), dtype=np.uint8)
    for v in ((slice(0, 5), slice(0, 5)), (slice(0, 5), slice(0, 3))):
        kb.colour_pass(m[v], lev[v], links[v], 0, we, wd, 1.0, 0, 0)
        kb.half_sweep(m[v], lev[v], links[v], 0, we, wd, 1.0, 0, 0)
        kb.jacobi(m[v], lev[v], m.copy()[v], lev.copy()[v], links[v], we, wd)
    kb.residual(m, lev, links, we, wd)
    return kb


def slave_main(prog: str, timeout: float, persistent: bool = False) -> int:
    """Everything a slave rank does; returns its exit status.  ``persistent`` (the
    planner service): one round after another until rank 0 says exit; between
    rounds rank 0 pings, so a silent rank 0 still ends the job.  ``prog`` names
    the command in the message of a lost rank."""
    comm = world()
    try:
        try:
            # now, while rank 0 loads the map and builds the problem, not in the round's
            # set-up, which the solve (and the service) waits for
            warm_slave()
        except (ValueError, OSError, MemoryError):
            pass                       # the round's own set-up reports it
        while True:
            cfg = recv_config(comm, max(timeout, SETUP_TIMEOUT))
            if isinstance(cfg, Exit):
                return cfg.code                        # rank 0 says why
            if isinstance(cfg, Ping):           # answered: rank 0 learns this rank is alive
                wait([comm.Isend(np.zeros(1), dest=0, tag=TAG_PONG)], timeout, "lost rank 0 (ping)")
                continue
            if isinstance(cfg, Calibrate):
                from .balance import calibrate
                rate = np.array([calibrate(warm_kernels(), cfg.seconds)])
                wait([comm.Igather(rate, None, root=0)], max(timeout, SETUP_TIMEOUT),
                     "lost rank 0 (calibration)")
                continue
            code = _slave_round(comm, cfg)
            if not persistent:
                return code
    except LostRank as e:
        abort(comm, prog, f"rank {comm.Get_rank()}: {e}")
        return 3
    except Exception:                                  # a bug: say where, end the job now
        traceback.print_exc()
        abort(comm, prog, f"rank {comm.Get_rank()}: internal error (traceback above)", code=4)
        return 4


def _slave_round(comm, cfg: RoundSetup) -> int:
    """One configuration's relaxation: set up, report, relax, finish; 1 if some
    slave could not start (rank 0 says why)."""
    # the slaves' own communicator, made among them alone: rank 0 takes part in no
    # collective that a slave lost with its host would hold for good (a Split here
    # left rank 0 spinning in it, the service deaf, and no restart: run BF)
    world = comm.Get_group()
    others = world.Excl([0])
    slaves = comm.Create_group(others)
    others.Free()
    world.Free()
    status = np.zeros(STATUS_BYTES, dtype=np.uint8)
    host = socket.gethostname().encode()[:HOST_BYTES]
    status[:len(host)] = np.frombuffer(host, dtype=np.uint8)
    slave = Slave(comm, slaves, cfg)                   # receives its block first, so
    try:                                               # the master's sends complete
        _fault(comm.Get_rank(), "setup")
        slave.prepare()
    except (ValueError, OSError, MemoryError) as e:
        msg = (str(e) or type(e).__name__).encode()[:STATUS_BYTES - HOST_BYTES]
        status[HOST_BYTES:HOST_BYTES + len(msg)] = np.frombuffer(msg, dtype=np.uint8)
    setup = max(cfg.timeout, SETUP_TIMEOUT)        # the go waits for the slowest slave's set-up
    wait([comm.Igather(status, None, root=0)], setup, "lost rank 0 (set-up)")
    go = np.zeros(1, dtype=np.int64)
    wait([comm.Ibcast(go, root=0)], setup, "lost rank 0 (go signal)", sleep=SETUP_POLL)
    if not go[0]:                                      # some slave could not start
        if slave.cmd_req is not None:
            slave.cmd_req.Cancel()
            slave.cmd_req.Wait()
        slave.free()
        return 1
    slave.run()
    return 0
