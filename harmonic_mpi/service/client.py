"""A client of the planner service: a DEALER socket with the Lazy Pirate retry of
the ZeroMQ guide (no reply within ``timeout``: close the socket, open a new one,
send again; after ``retries`` tries in all, give up with ``PlannerTimeout``).

Every request the service takes is safe to resend: setting a goal, a robot pose or
obstacles twice leaves the state of setting it once, and unsetting what is not set
is no error.

    with PlannerClient("tcp://127.0.0.1:5555") as planner:
        planner.request("set_robot", x=1.0, y=2.0, theta=0.0)
        planner.request("set_goal", x=8.0, y=5.0)
        cmd = planner.request("get_command")      # cmd["direction"]: world frame, y up
"""
from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass

import msgpack
import zmq

from . import protocol as P


class ClientError(Exception):
    """Base of the errors ``PlannerClient.request`` raises."""


class PlannerError(ClientError):
    """The service answered with an error: ``reason`` (protocol.REASONS) and ``reply``."""

    def __init__(self, reply: dict):
        self.reply, self.reason = reply, reply.get("reason")
        super().__init__(f"planner refused the request ({self.reason}): {reply.get('error')}")


class PlannerTimeout(ClientError):
    """No reply after every try."""


@dataclass
class Curve:
    """CURVE keys of a client: the server's public key and the client's own pair
    (z85 bytes, as zmq.auth.load_certificate returns them)."""
    server_public: bytes
    public: bytes
    secret: bytes

    @classmethod
    def from_files(cls, server_public_file, client_secret_file) -> "Curve":
        import zmq.auth
        server_public, _ = zmq.auth.load_certificate(server_public_file)
        public, secret = zmq.auth.load_certificate(client_secret_file)
        if not secret:
            raise ValueError(f"{client_secret_file}: holds no secret key")
        return cls(server_public, public, secret)


def dealer(ctx: zmq.Context, endpoint: str, curve: Curve = None):
    """A DEALER socket connected to the service, with CURVE keys if given; linger 0, so
    a closed socket drops what it had not sent (the Lazy Pirate retries resend)."""
    sock = ctx.socket(zmq.DEALER)
    sock.linger = 0
    if curve:
        sock.curve_serverkey = curve.server_public
        sock.curve_publickey, sock.curve_secretkey = curve.public, curve.secret
    sock.connect(endpoint)
    return sock


class PlannerClient:
    def __init__(self, endpoint: str, timeout: float = 0.5, retries: int = 3, curve: Curve = None,
                 context: zmq.Context = None):
        if not timeout > 0 or retries < 1:
            raise ValueError("timeout must be positive and retries at least 1")
        self.endpoint, self.timeout, self.retries, self.curve = endpoint, timeout, retries, curve
        self.ctx = context or zmq.Context.instance()
        self._ids = itertools.count(1)
        self.sock = None
        self._open()

    def _open(self):
        self.sock = dealer(self.ctx, self.endpoint, self.curve)

    def request(self, kind: str, **fields) -> dict:
        """Send one request and return its ``<kind>_ok`` reply; ``PlannerError`` for an
        error reply, ``PlannerTimeout`` when no try was answered in time."""
        rid = next(self._ids)
        payload = P.encode(P.request(kind, rid, **fields))
        for attempt in range(self.retries):
            if attempt:                  # Lazy Pirate: a fresh socket, then resend
                self.sock.close(linger=0)
                self._open()
            deadline = time.monotonic() + self.timeout
            reply = self._wait(rid, deadline) if self._send(payload, deadline) else None
            if reply is not None:
                if reply.get("type") == "error":
                    raise PlannerError(reply)
                return reply
        raise PlannerTimeout(f"no reply from {self.endpoint} to {kind!r} after {self.retries} "
                             f"tries of {self.timeout:g} s")

    def _send(self, payload, deadline) -> bool:
        """Send within the try's time.  A DEALER with no peer blocks a plain send:
        one whose CURVE handshake the service refused has none, and a refused client's
        retry waited there for good (seen in CI, with the machine loaded)."""
        left = deadline - time.monotonic()
        if left <= 0 or not self.sock.poll(math.ceil(left * 1e3), zmq.POLLOUT):
            return False
        try:
            self.sock.send(payload, zmq.NOBLOCK)
        except zmq.Again:
            return False
        return True

    def _wait(self, rid, deadline):
        while (left := deadline - time.monotonic()) > 0:
            if not self.sock.poll(math.ceil(left * 1e3), zmq.POLLIN):
                return None
            frames = self.sock.recv_multipart()
            try:
                reply = msgpack.unpackb(frames[-1], raw=False)
            except Exception:            # not the service's: wait on
                continue
            if isinstance(reply, dict) and reply.get("id") == rid:
                return reply             # (a late reply to an earlier request is skipped)
        return None

    def close(self):
        if self.sock is not None:
            self.sock.close(linger=0)
            self.sock = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
