"""The controller's endpoint for views (``spott-controller --ui``; docs/view.md).

One ZeroMQ ROUTER, bound on loopback or ipc.  A view (a DEALER) sends ``subscribe``
and gets the state so far (the map, the trajectory, the sonar map); from then on the
controller pushes every message (frames, the sonar map) to it, for SUBSCRIPTION_S
seconds after its last ``subscribe`` or ``renew``.  A view that stops renewing is
dropped; a slow one loses messages (the socket never blocks the loop).

Steering requests (``set_goal``, ``add_obstacle``, ``remove_obstacle``) are handed to the controller's
tick, which checks them, acts through its own planner messages, and answers.
Requests are msgpack maps ``{"v": 1, "type", "id", ...}`` as the planner's are.
"""
from __future__ import annotations

import time

import msgpack
import zmq

from harmonic_mpi.errors import UserError
from harmonic_mpi.service.protocol import is_local_endpoint

SUBSCRIPTION_S = 3.0
MAX_REQUEST = 4096          # bytes: steering requests are small
SEND_HWM = 50               # messages queued for one view before it loses some
STEERING = ("set_goal", "add_obstacle", "remove_obstacle")


class UiSocket:
    def __init__(self, ctx: zmq.Context, endpoint: str, clock=time.monotonic):
        if not endpoint.startswith(("tcp://", "ipc://")):
            raise UserError(f"--ui {endpoint}: expected tcp://HOST:PORT or ipc://PATH")
        if not is_local_endpoint(endpoint):
            raise UserError(f"--ui {endpoint}: the view endpoint binds loopback or ipc only "
                            "(run spott-view on this host; it serves the page with a token)")
        self.clock = clock
        self.sock = ctx.socket(zmq.ROUTER)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.setsockopt(zmq.SNDHWM, SEND_HWM)
        self.sock.setsockopt(zmq.MAXMSGSIZE, MAX_REQUEST)
        try:
            self.sock.bind(endpoint)
        except zmq.ZMQError as e:
            self.sock.close()
            raise UserError(f"--ui {endpoint}: cannot bind: {e.strerror}") from None
        self.endpoint = self.sock.getsockopt_string(zmq.LAST_ENDPOINT)
        self.views = {}             # peer identity -> monotonic expiry
        self.stats = {"subscribes": 0, "dropped": 0, "bad": 0, "steering": 0}

    def poll(self, snapshot) -> list:
        """Read what views sent, never waiting.  ``subscribe`` is answered here with
        ``snapshot()``; steering requests come back as (peer, request) for the tick."""
        out = []
        while True:
            try:
                frames = self.sock.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                break
            peer, req = frames[0], self._decode(frames)
            if req is None:
                self.stats["bad"] += 1
                self._send(peer, {"v": 1, "type": "error", "id": None, "reason": "bad_request",
                                  "message": "expected a msgpack map {v: 1, type, id}"})
                continue
            kind = req["type"]
            if kind in ("subscribe", "renew"):
                self.views[peer] = self.clock() + SUBSCRIPTION_S
                body = snapshot() if kind == "subscribe" else {}
                self.stats["subscribes"] += kind == "subscribe"
                self._send(peer, {"v": 1, "type": f"{kind}_ok", "id": req["id"], **body})
            elif kind in STEERING:
                self.stats["steering"] += 1
                out.append((peer, req))
            else:
                self.reply_error(peer, req, "unknown_type", f"unknown type {kind!r}")
        return out

    @staticmethod
    def _decode(frames):
        if len(frames) != 2:
            return None
        try:
            req = msgpack.unpackb(frames[1], raw=False)
        except ValueError:
            return None
        if (not isinstance(req, dict) or req.get("v") != 1 or not isinstance(req.get("type"), str)
                or not isinstance(req.get("id"), int)):
            return None
        return req

    def reply(self, peer, req, **fields):
        self._send(peer, {"v": 1, "type": f"{req['type']}_ok", "id": req["id"], **fields})

    def reply_error(self, peer, req, reason, message):
        self._send(peer, {"v": 1, "type": "error", "id": req.get("id"), "reason": reason,
                          "message": message})

    def send(self, msg: dict):
        """Push ``msg`` to every view whose subscription is live."""
        now = self.clock()
        for peer, expiry in list(self.views.items()):
            if expiry < now:
                del self.views[peer]
                continue
            self._send(peer, msg)

    def _send(self, peer, msg):
        try:
            self.sock.send_multipart([peer, msgpack.packb(msg, use_bin_type=True)], zmq.NOBLOCK)
        except zmq.Again:           # the view is slow: it loses this one
            self.stats["dropped"] += 1
        except zmq.ZMQError:        # the peer is gone (ROUTER drops unroutable ones silently)
            self.stats["dropped"] += 1

    def close(self):
        self.sock.close(linger=0)
