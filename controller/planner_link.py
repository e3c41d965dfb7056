"""A non-blocking link to the planner service for a control loop (docs/controller.md).

``PlannerLink`` owns one DEALER socket.  ``send`` queues a request (an id, a deadline)
and returns at once; ``poll`` reads the replies that have arrived, never waiting, and
applies the retry policy:

- A request without a reply after ``timeout`` seconds is resent on a fresh socket
  (Lazy Pirate: close with linger 0, reopen, resend every outstanding request).
- After ``retries`` timeouts in a row without any reply the link is *down*: the
  outstanding requests are dropped and ``send`` refuses new ones (returns None).
- While down, every ``reconnect`` seconds the socket is reopened and a ``status``
  probe sent.  The first reply after being down brings the link up again and sets
  ``reconnected``; the caller then re-sends its state (goal, obstacles, pose).

Every request the service takes is safe to resend, so a resent request that had in
fact been served does no harm.  A reply whose id is not outstanding is skipped.
"""
from __future__ import annotations

import itertools
import time

import msgpack
import zmq

from harmonic_mpi.service import protocol as P
from harmonic_mpi.service.client import dealer


class PlannerLink:
    def __init__(self, endpoint: str, timeout: float = 0.2, retries: int = 2,
                 reconnect: float = 1.0, curve=None, context: zmq.Context = None,
                 clock=time.monotonic):
        if not timeout > 0 or retries < 1 or not reconnect > 0:
            raise ValueError("timeout and reconnect must be positive and retries at least 1")
        self.endpoint, self.timeout, self.retries, self.reconnect = endpoint, timeout, retries, reconnect
        self.curve, self.clock = curve, clock
        self.ctx = context or zmq.Context.instance()
        self._ids = itertools.count(1)
        self.pending = {}          # id -> [kind, payload, deadline]
        self.up = True             # optimistic until the first request times out
        self.reconnected = False   # set when a reply arrives after being down; the caller clears it
        self.failures = 0          # timeouts in a row
        self.last_reply = None     # clock() of the last reply of any kind
        self.reconnects = 0        # times the link came back up
        self.resends = 0           # requests resent on a fresh socket
        self.downs = 0             # times the link went down
        self._next_probe = 0.0
        self.sock = None
        self._open()

    # -- the socket -------------------------------------------------------------------

    def _open(self):
        if self.sock is not None:
            self.sock.close(linger=0)
        self.sock = dealer(self.ctx, self.endpoint, self.curve)

    def close(self):
        if self.sock is not None:
            self.sock.close(linger=0)
            self.sock = None

    # -- requests ---------------------------------------------------------------------

    def send(self, kind: str, **fields):
        """Queue one request; its id, or None when the link is down (nothing sent)."""
        if not self.up:
            return None
        return self._send(kind, fields)

    def _send(self, kind, fields):
        rid = next(self._ids)
        payload = P.encode(P.request(kind, rid, **fields))
        self.pending[rid] = [kind, payload, self.clock() + self.timeout]
        try:
            self.sock.send(payload, zmq.NOBLOCK)
        except zmq.Again:          # the pipe is full: the timeout resends it
            pass
        return rid

    def outstanding(self, kind: str) -> bool:
        """Whether a request of this kind awaits its reply."""
        return any(p[0] == kind for p in self.pending.values())

    def poll(self) -> list:
        """The replies that have arrived, as (kind, reply dict) pairs, in order; then the
        timeouts: resend on a fresh socket, go down, or probe while down.  Never blocks."""
        out = []
        while self.sock is not None:
            try:
                frames = self.sock.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                break
            try:
                reply = msgpack.unpackb(frames[-1], raw=False)
            except ValueError:   # msgpack's errors (FormatError, ExtraData, bad UTF-8) are
                continue         # ValueErrors: a garbled reply is dropped, its request resent
            if not isinstance(reply, dict):
                continue
            entry = self.pending.pop(reply.get("id"), None)
            if entry is None:
                continue                         # late, or an answer to a dropped request
            self.last_reply = self.clock()
            self.failures = 0
            if not self.up:
                self.up, self.reconnected = True, True
                self.reconnects += 1
            if not self._is_probe(entry):
                out.append((entry[0], reply))
        self._timeouts()
        return out

    def _is_probe(self, entry) -> bool:
        return len(entry) > 3 and entry[3] == "probe"

    def _timeouts(self):
        now = self.clock()
        if not self.up:
            if now >= self._next_probe:          # reconnect: a fresh socket and a probe
                self._open()
                self.pending.clear()
                rid = self._send("status", {})
                self.pending[rid].append("probe")
                self.pending[rid][2] = now + self.reconnect
                self._next_probe = now + self.reconnect
            return
        if not any(p[2] <= now for p in self.pending.values()):
            return
        self.failures += 1
        if self.failures >= self.retries:        # down: drop everything, probe from now on
            self.up = False
            self.downs += 1
            self.pending.clear()
            self._next_probe = now
            self._timeouts()
            return
        self._open()                             # Lazy Pirate: fresh socket, resend all
        for entry in self.pending.values():
            entry[2] = now + self.timeout
            self.resends += 1
            try:
                self.sock.send(entry[1], zmq.NOBLOCK)
            except zmq.Again:
                pass

    def ok(self, within: float) -> bool:
        """Up, no request timed out since the last reply, and a reply arrived within the
        last ``within`` seconds."""
        return self.up and self.failures == 0 and self.last_reply is not None and self.clock() - self.last_reply <= within
