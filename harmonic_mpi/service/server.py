"""The planner service: ``Service`` (the requests) and ``serve`` (the socket loop);
its command line is ``harmonic_mpi.cli.serve`` (docs/service.md).

One thread: the ROUTER socket is polled between the engine's steps, with timeout 0
while the field iterates (a request waits at most one step: one Gauss-Seidel sweep
of each level with rbgs, about 1.3 ms on 512 x 512) and 50 ms once it has
converged or has no goal.
"""
from __future__ import annotations

import math
import sys
import time
from collections import Counter

import zmq

from ..mpi.guard import LostRank
from . import protocol as P, startup, supervisor
from .protocol import ProtocolError
from .state import ServiceState

GRACE_S = 0.0003           # after a reply, wait this long for the same client's next one
ESCAPE_MARGIN = 2          # cells beyond the padding where a blocked robot is led out
BURST_S = 0.002            # then sweep: serving never holds the field up for longer


class Service:
    """The requests, answered from a ``ServiceState`` (what the clients said) and a
    ``FieldEngine`` (the field).  ``handle`` takes ROUTER frames and returns the
    reply frames, so tests drive it without a socket."""

    def __init__(self, grid, engine, max_frame: int = P.MAX_FRAME, radius_cells: float = 0.0):
        self.state, self.engine, self.max_frame = ServiceState(grid, radius_cells), engine, max_frame
        self.endpoint = None                # the bound endpoint, once bound (status shows it)
        self.supervisor = supervisor.from_env()     # restarts so far, under harmonic-supervise
        self.requests, self.errors = Counter(), Counter()
        self.started = time.monotonic()
        self.stopping = self.shutdown_asked = False
        self.handlers = {kind: getattr(self, f"_{kind}") for kind in P.SCHEMA}

    # -- one message ----------------------------------------------------------------

    def handle(self, frames: list) -> list:
        """Reply frames for one ROUTER message: [identity, (b"",) payload]."""
        if len(frames) == 2:
            envelope, payload = frames[:1], frames[1]
        elif len(frames) == 3 and frames[1] == b"":
            envelope, payload = frames[:2], frames[2]
        else:
            return frames[:1] + [self._fail(ProtocolError(
                "bad_frame", f"expected [identity, (empty,) payload], got {len(frames)} frames"))]
        try:
            req = P.decode(payload, self.max_frame)
        except ProtocolError as e:
            return envelope + [self._fail(e)]
        kind = req["type"]
        self.requests[kind] += 1        # now, so that a status reply counts itself
        try:
            return envelope + [self._reply(req)]
        except ProtocolError as e:      # refused: counted in errors only, as a decoding error is
            self.requests[kind] -= 1
            if not self.requests[kind]:
                del self.requests[kind]
            e.id = req["id"]
            return envelope + [self._fail(e)]

    def _reply(self, req) -> bytes:
        try:
            reply = P.ok(req, **self.handlers[req["type"]](req))
        except (ProtocolError, LostRank):   # LostRank: the MPI job is broken, end the service
            raise
        except Exception as e:          # a bug: say so, keep serving
            print(f"harmonic-planner: internal error on {req['type']}: {type(e).__name__}: {e}",
                  file=sys.stderr)
            raise ProtocolError("internal", f"internal error: {type(e).__name__}") from None
        data = P.encode(reply)
        if len(data) > self.max_frame:
            raise ProtocolError("too_large", f"the reply of {len(data)} bytes exceeds --max-frame")
        return data

    def _fail(self, e: ProtocolError) -> bytes:
        self.errors[e.reason] += 1
        return P.encode(P.error(e))

    # -- keeping the field in step with the state ---------------------------------

    def _sync(self, map_changed: bool = False) -> dict:
        """Give the engine the state's map and active goal where they changed; the
        fields every changing request answers with."""
        active = self.state.active_goal()
        eng = self.engine
        if active is None:
            if eng.goal is not None:
                eng.clear_goal()
            if map_changed:                 # kept for the goal to come
                eng.update_map(blocked=self.state.blocked())
        elif map_changed or active[1] != eng.goal:
            eng.update_map(blocked=self.state.blocked() if map_changed else None,
                           goal=active[1] if active[1] != eng.goal else None)
        return {"map_version": self.state.version, "converged": eng.converged, "note": eng.note}

    # -- the requests ---------------------------------------------------------------

    def _set_goal(self, req):
        out = {"changed": self.state.set_goal(req["x"], req["y"]), **self._sync()}
        startup.mark("goal")
        return out

    def _unset_goal(self, req):
        return {"changed": self.state.unset_goal(), **self._sync()}

    def _set_intermediate(self, req):
        return {"changed": self.state.set_intermediate(req["name"], req["x"], req["y"]),
                **self._sync()}

    def _unset_intermediate(self, req):
        return {"changed": self.state.unset_intermediate(req["name"]), **self._sync()}

    def _add_obstacles(self, req):
        changed = self.state.add_obstacles(self.state.mask(req.get("cells", ()), req.get("rects", ())))
        return {"changed": changed, **self._sync(map_changed=changed)}

    def _remove_obstacles(self, req):
        changed = self.state.remove_obstacles(self.state.mask(req.get("cells", ()),
                                                              req.get("rects", ())))
        return {"changed": changed, **self._sync(map_changed=changed)}

    def _set_robot(self, req):
        cell = self.state.set_robot(req["x"], req["y"], req["theta"])
        self.engine.set_robot(cell)
        return {"cell": list(cell), "converged": self.engine.converged}

    def _get_command(self, req):
        eng, st = self.engine, self.state
        # the levels may hold a vector on a blocked cell (a coarse block around a wall
        # cell has free parts), and an engine reads only its own levels: say none here
        blocked = st.robot_blocked()
        level, vec = (None, None) if blocked else eng.vector()
        direction = None if vec is None else [vec[0], -vec[1]]   # rows grow down, y up
        escape = self._escape() if blocked else None
        if escape is not None:
            escape, direction = escape
        if direction is not None:
            startup.mark("command")
        out = {"direction": direction,
               "level": level, "focus": eng.focus and not blocked, "converged": eng.converged,
               "map_version": st.version,
               "age": None if eng.planner is None else time.monotonic() - eng.restarted_at,
               "at_goal": eng.robot is not None and eng.robot == eng.goal,
               "goal": self._goal()}
        if escape is not None:
            out["escape"] = list(escape)
            out["note"] = (f"the robot's cell {st.robot[0]} is blocked: leading it out to the "
                           f"free cell {escape}")
        elif vec is None:
            out["note"] = f"the robot's cell {st.robot[0]} is blocked" if blocked else eng.why_none()
        return out

    def _escape(self):
        """(cell, unit world direction) from the robot's pose to the nearest free cell
        connected to the goal, at most the padding and two cells away; None without
        one (the robot then stands, as it must deep inside an obstacle)."""
        st = self.state
        g, (x, y, _) = st.grid, st.robot[1]
        near = ((x - g.origin[0]) / g.resolution, g.height - (y - g.origin[1]) / g.resolution)
        cell = self.engine.escape(near, math.ceil(st.radius_cells) + ESCAPE_MARGIN)
        if cell is None:
            return None
        cx, cy = g.cell_to_world(*cell)
        d = math.hypot(cx - x, cy - y)
        return cell, ([(cx - x) / d, (cy - y) / d] if d > 0 else None)

    def _goal(self):
        """The steering goal as it was given: {"name": None for the task goal, "x", "y"}."""
        active = self.state.active_goal()
        return None if active is None else {"name": active[0], "x": active[2][0], "y": active[2][1]}

    def _get_field(self, req):
        k = req.get("level", 0)
        levels = self.engine.levels()
        if levels and k >= len(levels):
            raise ProtocolError("bad_value", f"level {k}: there are {len(levels)} levels (0 to "
                                             f"{len(levels) - 1})")
        log_v, blocked, origin = self.engine.field(k) if levels else self.engine.field()
        if log_v is None:
            raise ProtocolError("no_field", f"no field yet: {self.engine.note or 'not solved yet'}")
        factor = P.field_factor(log_v.shape, self.max_frame)
        if not factor:
            raise ProtocolError("field_too_large", f"a {log_v.shape[1]}x{log_v.shape[0]} field "
                                                   f"does not fit --max-frame {self.max_frame}")
        lv, bl = P.downsample(log_v, blocked, factor)
        level = levels[k]
        # factor and resolution are the level's cells against the map's, downsampling included
        return {**P.pack_field(lv, bl), "origin": list(origin), "level": k,
                "factor": factor * level.factor,
                "resolution": self.state.grid.resolution * factor * level.factor,
                "map_version": self.state.version,
                "converged": self.engine.converged if k == 0 else bool(level.converged)}

    def _status(self, req=None):
        eng, st = self.engine, self.state
        g, window = st.grid, eng.window_origin()
        return {"requests": dict(self.requests), "errors": dict(self.errors),
                "sweeps": eng.steps, "sweeps_per_second": eng.sweeps_per_second(),
                "levels": [lev.as_dict() for lev in eng.levels()], "converged": eng.converged,
                "restarts": eng.restarts, "map_version": st.version,
                "uptime": time.monotonic() - self.started,
                "map": {"shape": [g.height, g.width], "resolution": g.resolution,
                        "origin": [float(g.origin[0]), float(g.origin[1])]},
                "robot": None if st.robot is None else list(st.robot[1]),
                "goal": self._goal(), "intermediates": list(st.intermediates),
                "intermediate_goals": [{"name": k, "x": xy[0], "y": xy[1]}
                                       for k, (_, xy) in st.intermediates.items()],
                "note": eng.note,
                "hosts": eng.hosts(), "balance": eng.balance_status(), "rounds": eng.round_count(),
                "window": None if window is None else list(window),
                "endpoint": self.endpoint, "supervisor": self.supervisor,
                "startup": startup.marks()}

    def _shutdown(self, req):
        self.stopping = self.shutdown_asked = True
        return {}

    # -- stepping -------------------------------------------------------------------

    def tick(self):
        try:
            self.engine.tick()
        except LostRank:                # the MPI job is broken: nothing can be served
            raise
        except Exception as e:          # a bug: drop the field, say so once, keep serving
            print(f"harmonic-planner: internal error in a step: {type(e).__name__}: {e}",
                  file=sys.stderr)
            self.engine.drop_field(e)


# -- the socket loop ----------------------------------------------------------------

def serve(service: Service, sock, grace: float = GRACE_S):
    poller = zmq.Poller()
    poller.register(sock, zmq.POLLIN)
    while not service.stopping:
        if poller.poll(service.engine.poll_ms()):
            _burst(service, sock, grace)
        if not service.stopping:
            service.tick()


def _burst(service, sock, grace):
    """Answer what is queued.  While the field iterates, also what comes within
    ``grace`` of the last reply (a client that just had an answer often asks again
    at once, and sweeping first would make it wait a whole step), for BURST_S at most."""
    start = last = time.perf_counter()
    while not service.stopping:
        try:
            frames = sock.recv_multipart(zmq.NOBLOCK)
        except zmq.Again:
            now = time.perf_counter()
            if not service.engine.iterating or now - last >= grace or now - start >= BURST_S:
                return
            continue
        try:
            sock.send_multipart(service.handle(frames), zmq.NOBLOCK)
        except zmq.Again:               # the client's queue is full: drop, as ROUTER does
            pass
        last = time.perf_counter()
        if service.engine.iterating and last - start >= BURST_S:
            return
