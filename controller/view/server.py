"""``spott-view``: the SPOTT GUI, a live web page of the planner, the robot and its
sonar, that a user steers (docs/view.md).

It attaches to parts that are running: the controller's view endpoint
(``spott-controller --ui``) for the robot, the sonar, the rules and the map
database, and, with ``--planner``, the planner service for its status and its
levels' fields.  The page (``static/``) gets everything over one WebSocket, as
JSON; a click sets a goal and a drag adds an obstacle, both sent to the
controller, which acts through its own planner messages.

The page binds loopback unless told otherwise; any other bind needs ``--token``
(or ``$SPOTT_VIEW_TOKEN``), which the page's URL and its WebSocket must carry.
"""
from __future__ import annotations

import asyncio
import base64
import hmac
import itertools
import json
import math
import os
import signal
import sys
import time
from pathlib import Path

import msgpack
import zmq
import zmq.asyncio

from harmonic_mpi.errors import ArgumentParser, UserError
from harmonic_mpi.service.protocol import is_loopback

from ..bind import check_peers, parse_bind

from ..ui import STEERING
from ..watch import PlannerWatch

PROG = "spott-view"
STATIC = Path(__file__).parent / "static"
RENEW_S = 1.0               # subscribe again this often (the controller drops us after 3 s)
LOST_S = 3.0                # no message for this long: a fresh socket, subscribe again
STEER_TIMEOUT_S, STEER_TRIES = 1.0, 2
WATCH_POLL_S = 0.05
MAX_WS_MESSAGE = 4096       # what the page sends is small
SEND_TIMEOUT_S = 1.0        # a page that takes longer to read a message is dropped


def build_parser():
    p = ArgumentParser(prog=PROG, description="The SPOTT GUI: a live web view of the planner, "
                       "the robot and its sonar (docs/view.md).")
    p.add_argument("--controller", required=True, metavar="ENDPOINT",
                   help="the controller's view endpoint (spott-controller --ui)")
    p.add_argument("--planner", metavar="ENDPOINT", help="the planner service, for its status "
                   "and fields (without it the page shows the robot side only)")
    p.add_argument("--bind", default="127.0.0.1:8765", metavar="[HOST:]PORT",
                   help="where the page is served (default 127.0.0.1:8765; port 0: any)")
    p.add_argument("--token", help="required for a non-loopback bind (else $SPOTT_VIEW_TOKEN)")
    p.add_argument("--curve-server-key", metavar="F", help="the planner's CURVE public key file")
    p.add_argument("--curve-client-key", metavar="F", help="this client's CURVE secret key file")
    return p


def to_json(msg: dict) -> str:
    """bytes (fields, maps) go as base64; non-finite floats as null."""
    def fix(v):
        if isinstance(v, bytes):
            return {"b64": base64.b64encode(v).decode()}
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: fix(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [fix(x) for x in v]
        return v
    return json.dumps(fix(msg), separators=(",", ":"))


class ControllerFeed:
    """The controller's view endpoint, subscribed and renewed; steering requests with
    a timeout and one retry: both are safe to resend (the same goal again, or a
    rectangle the controller already holds, changes nothing)."""

    def __init__(self, ctx: zmq.asyncio.Context, endpoint: str, on_message):
        self.ctx, self.endpoint, self.on_message = ctx, endpoint, on_message
        self.sock = None
        self.ids = itertools.count(1)
        self.waiting = {}                 # id -> future
        self.last = 0.0
        self.up = False
        self.stats = {"messages": 0, "resubscribes": 0}

    def _open(self):
        if self.sock is not None:
            self.sock.close(linger=0)
        self.sock = self.ctx.socket(zmq.DEALER)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.connect(self.endpoint)

    async def _send(self, kind, rid=None, **fields):
        rid = next(self.ids) if rid is None else rid
        await self.sock.send(msgpack.packb({"v": 1, "type": kind, "id": rid, **fields}))
        return rid

    async def run(self):
        self._open()
        await self._send("subscribe")
        renew = time.monotonic() + RENEW_S
        self.last = time.monotonic()
        while True:
            timeout = max(0.0, renew - time.monotonic())
            if await self.sock.poll(timeout * 1e3, zmq.POLLIN):
                data = await self.sock.recv()
                try:
                    msg = msgpack.unpackb(data, raw=False)
                except ValueError:
                    continue
                if not isinstance(msg, dict):
                    continue
                self.last, self.up = time.monotonic(), True
                self.stats["messages"] += 1
                fut = self.waiting.pop(msg.get("id"), None)
                if fut is not None and not fut.done():
                    fut.set_result(msg)
                elif msg.get("type") == "subscribe_ok":
                    await self.on_message({"kind": "snapshot", **msg})
                elif "kind" in msg:
                    await self.on_message(msg)
            now = time.monotonic()
            if now - self.last > LOST_S:            # the controller is gone or restarted
                if self.up:
                    self.up = False
                    await self.on_message({"kind": "controller_lost", "unix": time.time()})
                self.stats["resubscribes"] += 1
                self._open()
                await self._send("subscribe")
                self.last = now
                renew = now + RENEW_S
            elif now >= renew:
                await self._send("renew")
                renew = now + RENEW_S

    async def steer(self, kind: str, **fields) -> dict:
        rid = next(self.ids)
        for _ in range(STEER_TRIES):
            fut = asyncio.get_running_loop().create_future()
            self.waiting[rid] = fut
            await self._send(kind, rid, **fields)
            try:
                return await asyncio.wait_for(fut, STEER_TIMEOUT_S)
            except asyncio.TimeoutError:
                self.waiting.pop(rid, None)
        return {"type": "error", "reason": "timeout",
                "message": f"the controller did not answer within {STEER_TRIES} x {STEER_TIMEOUT_S:g} s"}


class View:
    """The state a new page needs, the pages connected, and what feeds them."""

    def __init__(self, args, token):
        self.args, self.token = args, token
        self.ctx = zmq.asyncio.Context()
        self.pages = set()
        self.snapshot = None          # the controller's subscribe_ok
        self.frame = None
        self.sonar_map = None
        self.planner = None
        self.fields = {}              # level -> the latest field message
        self.path = None
        self.trajectory = []
        self.feed = ControllerFeed(self.ctx, args.controller, self.on_message)
        self.watch = None
        if args.planner:
            curve = None
            if args.curve_server_key:
                from harmonic_mpi.service.client import Curve
                curve = Curve.from_files(args.curve_server_key, args.curve_client_key)
            self.watch = PlannerWatch(args.planner, curve=curve)
        self.stats = {"sent": 0, "dropped_pages": 0, "steering": 0}

    # -- what comes in -------------------------------------------------------------------

    async def on_message(self, msg):
        kind = msg.get("kind")
        if kind == "snapshot":
            self.snapshot = msg
            self.trajectory = [list(p) for p in msg.get("trajectory", [])]
            self.sonar_map = msg.get("sonar_map")
            await self.broadcast(self.hello())
            return
        if kind == "frame":
            self.frame = msg
            if msg.get("pose") is not None:
                self.trajectory.append([msg["t"], *msg["pose"]])
        elif kind == "sonar_map":
            self.sonar_map = msg
        elif kind == "planner":
            self.planner = msg
        elif kind == "field":
            self.fields[msg["level"]] = msg
        elif kind == "path":
            self.path = msg
        msg = {**msg, "sent_unix": time.time()}
        await self.broadcast(msg)

    async def poll_watch(self):
        while True:
            f = self.frame or {}
            level = (f.get("command") or {}).get("level")
            for msg in self.watch.take(f.get("pose"), level=level):
                await self.on_message(msg)
            await asyncio.sleep(WATCH_POLL_S)

    def hello(self) -> dict:
        s = self.snapshot or {}
        return {"kind": "hello", "unix": time.time(), "map": s.get("map"),
                "trajectory": self.trajectory, "goals": s.get("goals"),
                "started_unix": s.get("started_unix"), "sonar_map": self.sonar_map,
                "frame": self.frame, "planner": self.planner, "path": self.path,
                "fields": list(self.fields.values()), "planner_endpoint": self.args.planner,
                "controller_endpoint": self.args.controller}

    async def broadcast(self, msg):
        if not self.pages:
            return
        text = to_json(msg)
        for ws in list(self.pages):
            try:
                await asyncio.wait_for(ws.send_str(text), SEND_TIMEOUT_S)
                self.stats["sent"] += 1
            except (asyncio.TimeoutError, ConnectionError, RuntimeError):
                self.pages.discard(ws)
                self.stats["dropped_pages"] += 1
                await ws.close()

    # -- the web side --------------------------------------------------------------------

    def _allowed(self, request) -> bool:
        if self.token is None:
            return True
        given = request.query.get("token", "")
        return hmac.compare_digest(given.encode(), self.token.encode())

    async def index(self, request):
        from aiohttp import web
        if not self._allowed(request):
            return web.Response(status=403, text="spott-view: a token is required (?token=...)\n")
        return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def websocket(self, request):
        from aiohttp import WSMsgType, web
        if not self._allowed(request):
            return web.Response(status=403, text="spott-view: a token is required\n")
        ws = web.WebSocketResponse(max_msg_size=MAX_WS_MESSAGE, heartbeat=10.0)
        await ws.prepare(request)
        await ws.send_str(to_json(self.hello()))
        self.pages.add(ws)
        try:
            async for m in ws:
                if m.type == WSMsgType.TEXT:
                    await ws.send_str(to_json(await self.from_page(m.data)))
        finally:
            self.pages.discard(ws)
        return ws

    async def from_page(self, text: str) -> dict:
        """A page's steering request, checked for its shape (the controller checks the
        values) and sent on; the controller's answer goes back to that page."""
        try:
            req = json.loads(text)
        except ValueError:
            return {"kind": "steer_reply", "ok": False, "message": "not JSON"}
        if not isinstance(req, dict) or req.get("type") not in STEERING:
            return {"kind": "steer_reply", "ok": False,
                    "message": "type must be set_goal, add_obstacle or remove_obstacle"}
        fields = ({"x": req.get("x"), "y": req.get("y")} if req["type"] == "set_goal"
                  else {"rect": req.get("rect")})
        self.stats["steering"] += 1
        reply = await self.feed.steer(req["type"], **fields)
        ok = reply.get("type") == f"{req['type']}_ok"
        return {"kind": "steer_reply", "ok": ok, "request": req["type"], "seq": req.get("seq"),
                "message": None if ok else reply.get("message"), "reply": reply if ok else None}

    async def stats_page(self, request):
        from aiohttp import web
        if not self._allowed(request):
            return web.Response(status=403)
        return web.json_response({**self.stats, "pages": len(self.pages),
                                  "controller": {"up": self.feed.up, **self.feed.stats},
                                  "planner": None if self.watch is None else self.watch.stats})

    def app(self):
        from aiohttp import web
        app = web.Application(client_max_size=MAX_WS_MESSAGE)
        app.router.add_get("/", self.index)
        app.router.add_get("/ws", self.websocket)
        app.router.add_get("/stats", self.stats_page)
        app.router.add_get("/favicon.ico", lambda request: web.Response(status=204))
        app.router.add_static("/static/", STATIC, show_index=False)
        return app

    async def serve(self, host, port):
        from aiohttp import web
        runner = web.AppRunner(self.app(), access_log=None)
        await runner.setup()
        site = web.TCPSite(runner, host, port)
        try:
            await site.start()
        except OSError as e:
            await runner.cleanup()
            raise UserError(f"--bind {host}:{port}: cannot bind: {e.strerror}") from None
        bound = runner.addresses[0]
        shown = f"[{bound[0]}]" if ":" in bound[0] else bound[0]
        url = f"http://{shown}:{bound[1]}/" + (f"?token={self.token}" if self.token else "")
        print(f"{PROG}: serving on {url}", file=sys.stderr, flush=True)
        tasks = [asyncio.create_task(self.feed.run())]
        if self.watch is not None:
            tasks.append(asyncio.create_task(self.poll_watch()))
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        try:
            await stop.wait()
        finally:
            for t in tasks:
                t.cancel()
            for ws in list(self.pages):
                await ws.close()
            await runner.cleanup()
            if self.watch is not None:
                self.watch.close()
            self.ctx.destroy(linger=0)
        return 0


def main(argv=None) -> int:
    try:
        args = build_parser().parse_args(argv)
        host, port = parse_bind(args.bind)
        check_peers(args)
        token = args.token or os.environ.get("SPOTT_VIEW_TOKEN") or None
        if token is not None and (len(token) < 16 or not token.isascii() or not token.isprintable()):
            raise UserError("--token: at least 16 printable ASCII characters")
        if not is_loopback(host) and token is None:
            raise UserError(f"--bind {host}: a non-loopback bind needs --token (or $SPOTT_VIEW_TOKEN)")
        view = View(args, token)
        return asyncio.run(view.serve(host, port))
    except (UserError, OSError, ValueError) as e:
        print(f"{PROG}: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
