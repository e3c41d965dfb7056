"""``spott-foxglove``: the run live in Foxglove, served from a process of its own
(docs/recording.md, "Live").

It reads the controller's view endpoint (``spott-controller --ui``; docs/view.md)
as a view does, asks the planner for its status and fields itself
(``PlannerWatch``), and serves both on foxglove-sdk's WebSocket server
(``LiveServer``: the recording's channels and schemas).  So the conversions and the
planner's fields cost the controller nothing: it builds and sends each tick's
messages, as for any view.  As with Nav2's foxglove_bridge, the viewer's work is
in a node of its own, and the robot's loop does not share a process with it.

``spott-controller --foxglove`` starts one as its child (``live_link.py``), on a
private view endpoint.  Run alone, it attaches to a controller already running
with ``--ui``.  The child's protocol, on its stdout, one line each:

- first, ``foxglove at URL``, or ``error: MESSAGE`` (then it exits 1);
- last, the JSON of what it sent: ``{"url", "sent": {topic: n}, "failed", "read"}``.

It ends when its stdin closes (with ``--stdin``: the controller gone, whichever
way), or on SIGINT/SIGTERM.  Every wait is bounded."""
from __future__ import annotations

import json
import signal
import sys
import threading
import time

import msgpack
import zmq

from harmonic_mpi.errors import ArgumentParser, UserError

from .bind import check_peers
from .live import LiveServer
from .watch import PlannerWatch

PROG = "spott-foxglove"
RENEW_S = 1.0               # the controller drops a view after 3 s without a renew
LOST_S = 3.0                # no message for this long: subscribe again (a fresh snapshot)
POLL_MS = 50                # the watch's messages wait at most this long
PASSED = ("frame", "sonar_map", "map")       # what the bridge takes from the controller


def build_parser():
    p = ArgumentParser(prog=PROG, description="The run live in Foxglove: the controller's view "
                       "endpoint and the planner's fields on a Foxglove WebSocket server "
                       "(docs/recording.md).")
    p.add_argument("--controller", required=True, metavar="ENDPOINT",
                   help="the controller's view endpoint (spott-controller --ui)")
    p.add_argument("--planner", metavar="ENDPOINT",
                   help="the planner service, for its status and fields")
    p.add_argument("--bind", default="127.0.0.1:8765", metavar="[HOST:]PORT",
                   help="where Foxglove connects (loopback; default 127.0.0.1:8765; port 0: any)")
    p.add_argument("--curve-server-key", metavar="F", help="the planner's CURVE public key file")
    p.add_argument("--curve-client-key", metavar="F", help="this client's CURVE secret key file")
    p.add_argument("--stdin", action="store_true",
                   help="end when stdin closes (a child of spott-controller)")
    return p


class Bridge:
    """One view subscription's messages and one planner watch, into one server."""

    def __init__(self, server: LiveServer, controller: str, watch: PlannerWatch | None):
        self.server, self.watch = server, watch
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.DEALER)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.connect(controller)
        self.read = self.failed = self.bad = 0
        self.pose = self.level = None
        self._id, self._renew_at, self._last = 0, 0.0, None

    def _ask(self, now: float) -> None:
        """Subscribe at first and after a silence (the snapshot has the map again),
        renew otherwise."""
        fresh = self._last is None or now - self._last > LOST_S
        self._id += 1
        try:                        # never blocks: a controller not there yet queues none
            self.sock.send(msgpack.packb({"v": 1, "type": "subscribe" if fresh else "renew",
                                          "id": self._id}), zmq.NOBLOCK)
        except zmq.Again:
            pass
        self._renew_at = now + RENEW_S
        if fresh:
            self._last = now

    def _send(self, msg: dict) -> None:
        try:
            self.server.send(msg)
        except Exception as e:      # the SDK's own errors lose one message, said once
            self.failed += 1
            if self.failed == 1:
                print(f"{PROG}: a {msg.get('kind')} message not sent ({type(e).__name__}: {e})",
                      file=sys.stderr, flush=True)

    def _take(self, body) -> None:
        if not isinstance(body, dict):
            self.bad += 1
            return
        if body.get("type") == "subscribe_ok":
            for kind in ("map", "sonar_map"):
                if isinstance(body.get(kind), dict):
                    self._send(body[kind])
            return
        if body.get("kind") not in PASSED:
            return                  # replies, and what the controller's own watch sends
        self.read += 1
        if body["kind"] == "frame":           # for the watch's descent path: checked first
            pose, command = body.get("pose"), body.get("command")
            if isinstance(pose, list) and len(pose) == 3 and all(isinstance(c, (int, float)) for c in pose):
                self.pose = pose
            level = command.get("level") if isinstance(command, dict) else None
            if isinstance(level, int) and not isinstance(level, bool):
                self.level = level
        self._send(body)

    def step(self) -> None:
        """One turn: renew when due, what the controller sent, what the watch has."""
        now = time.monotonic()
        if now >= self._renew_at:
            self._ask(now)
        if self.sock.poll(POLL_MS):
            while True:
                try:
                    raw = self.sock.recv(zmq.NOBLOCK)
                except zmq.Again:
                    break
                self._last = time.monotonic()
                try:
                    body = msgpack.unpackb(raw, raw=False)
                except Exception:   # msgpack's errors for bytes that are not one message
                    body = None
                self._take(body)
        if self.watch is not None:
            for msg in self.watch.take(self.pose, level=self.level):
                self._send(msg)

    def summary(self) -> dict:
        return {"url": self.server.url, "sent": dict(self.server.counts), "failed": self.failed,
                "read": self.read, "bad": self.bad}

    def close(self) -> None:
        if self.watch is not None:
            self.watch.close()
        self.server.close()
        self.sock.close()
        self.ctx.term()


def _ended_on(stdin: bool) -> threading.Event:
    """Set on SIGINT/SIGTERM, and with ``stdin`` when stdin closes."""
    done = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: done.set())
    if stdin:
        def read():
            while sys.stdin.buffer.read1(4096):
                pass
            done.set()
        threading.Thread(target=read, name="stdin", daemon=True).start()
    return done


def main(argv=None) -> int:
    try:
        args = build_parser().parse_args(argv)
        check_peers(args)
        curve = None
        if args.curve_server_key:
            from harmonic_mpi.service.client import Curve
            curve = Curve.from_files(args.curve_server_key, args.curve_client_key)
        server = LiveServer(args.bind, "--bind")     # OSError: "cannot serve on HOST:PORT: ..."
    except (UserError, OSError, ValueError) as e:
        print(f"error: {' '.join(str(e).split())}", flush=True)
        return 1
    done = _ended_on(args.stdin)
    # a recording's rates: fewer requests than a page, only the fields a viewer sees
    watch = None if args.planner is None else PlannerWatch(
        args.planner, curve=curve, status_hz=2.0, field_hz=1.0, pyramid_s=5.0, wants=server.wants_field)
    bridge = Bridge(server, args.controller, watch)
    print(f"foxglove at {server.url}", flush=True)
    try:
        while not done.is_set():
            bridge.step()
    finally:
        bridge.close()
        print(json.dumps(bridge.summary()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
