"""The halo exchange, in one place.

Each part swaps its edge cells with up to eight neighbours (edges and, for
blocks, corners: the nine-point kernel reads diagonal ghosts).  Buffers and
persistent requests are made once; ``start`` packs and starts, ``finish`` waits
under a deadline and unpacks.  Packing costs a copy of the edges only.
"""
from __future__ import annotations

import time

import numpy as np

from .guard import wait
from .tags import halo_tag
from .wire import SLAVE_POLL, SLAVE_SPIN

DIRECTIONS = [(-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)]


def _span(d: int, n: int, ghost: bool, depth: int = 1) -> slice:
    """Rows (or columns) of a block with n interior lines and ``depth`` ghost lines
    on each side: the ``depth`` edge lines on side d, or the ghost lines beyond
    them; d = 0 means all interior lines."""
    if d == 0:
        return slice(depth, n + depth)
    if d < 0:
        return slice(0, depth) if ghost else slice(depth, 2 * depth)
    return slice(n + depth, n + 2 * depth) if ghost else slice(n, n + depth)


class Halo:
    """``depth`` ghost rows above and below (columns always have one): two let
    strip Gauss-Seidel exchange once a sweep instead of once a half-sweep."""

    def __init__(self, comm, decomp, part: int, arrays, timeout: float, depth: int = 1):
        self.arrays = arrays
        self.timeout = timeout
        self.pending = False
        h, w = arrays[0].shape[0] - 2 * depth, arrays[0].shape[1] - 2
        self.seconds = 0.0       # time spent packing, starting, waiting, unpacking
        self.moves = []          # (array, send region, send buf, recv region, recv buf)
        self.requests = []
        self.peer_of_request = []
        for t, (di, dj) in enumerate(DIRECTIONS):
            peer = decomp.neighbour(part, di, dj)
            if peer is None:
                continue
            back = DIRECTIONS.index((-di, -dj))
            send = (_span(di, h, False, depth), _span(dj, w, False))
            recv = (_span(di, h, True, depth), _span(dj, w, True))
            for a, arr in enumerate(arrays):
                sbuf = np.empty_like(arr[send])
                rbuf = np.empty_like(arr[recv])
                self.moves.append((arr, send, sbuf, recv, rbuf))
                self.requests.append(comm.Send_init(sbuf, peer, tag=halo_tag(t, a)))
                self.requests.append(comm.Recv_init(rbuf, peer, tag=halo_tag(back, a)))
                self.peer_of_request += [peer, peer]

    def start(self):
        t0 = time.perf_counter()
        for arr, send, sbuf, _, _ in self.moves:
            sbuf[...] = arr[send]
        if self.requests:
            from mpi4py import MPI
            MPI.Prequest.Startall(self.requests)
            self.pending = True
        self.seconds += time.perf_counter() - t0

    def finish(self, rank_of_peer=lambda p: p):
        if not self.requests:
            return
        t0 = time.perf_counter()

        def missing(pending):
            lost = sorted({rank_of_peer(self.peer_of_request[i]) for i in pending})
            return f"lost rank {', '.join(map(str, lost))} (halo exchange)"

        wait(self.requests, self.timeout, missing, sleep=SLAVE_POLL, spin=SLAVE_SPIN)
        self.pending = False
        for arr, _, _, recv, rbuf in self.moves:
            arr[recv] = rbuf
        self.seconds += time.perf_counter() - t0

    def exchange(self, rank_of_peer=lambda p: p):
        self.start()
        self.finish(rank_of_peer)

    def free(self):
        for r in self.requests:
            r.Free()
