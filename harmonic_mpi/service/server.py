"""The planner service: ``Service`` (the requests) and ``serve`` (the socket loop);
its command line is ``harmonic_mpi.cli.serve`` (docs/service.md).

One thread: the ROUTER socket is polled between the engine's steps, with timeout 0
while the field iterates (a request waits at most one step: one Gauss-Seidel sweep
of each level with rbgs, about 1.3 ms on 512 x 512) and 50 ms once it has
converged or has no goal.
"""
from __future__ import annotations

import sys
import time
from collections import Counter

import zmq

from ..mpi.guard import LostRank
from . import protocol as P
from .protocol import ProtocolError
from .world import World

GRACE_S = 0.0003           # after a reply, wait this long for the same client's next one
BURST_S = 0.002            # then sweep: serving never holds the field up for longer


class Service:
    """The requests, answered from a ``World`` (what the clients said) and a
    ``FieldEngine`` (the field).  ``handle`` takes ROUTER frames and returns the
    reply frames, so tests drive it without a socket."""

    def __init__(self, grid, engine, max_frame: int = P.MAX_FRAME, radius_cells: float = 0.0):
        self.world, self.engine, self.max_frame = World(grid, radius_cells), engine, max_frame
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
        self.requests[req["type"]] += 1
        try:
            reply = P.ok(req, **self.handlers[req["type"]](req))
        except ProtocolError as e:
            e.id = req["id"]
            return envelope + [self._fail(e)]
        except LostRank:                # the MPI job is broken: end the service, named
            raise
        except Exception as e:          # a bug: say so, keep serving
            print(f"harmonic-planner: internal error on {req['type']}: {type(e).__name__}: {e}",
                  file=sys.stderr)
            return envelope + [self._fail(ProtocolError("internal", f"internal error: "
                                                                    f"{type(e).__name__}", req["id"]))]
        data = P.encode(reply)
        if len(data) > self.max_frame:
            return envelope + [self._fail(ProtocolError(
                "too_large", f"the reply of {len(data)} bytes exceeds --max-frame", req["id"]))]
        return envelope + [data]

    def _fail(self, e: ProtocolError) -> bytes:
        self.errors[e.reason] += 1
        return P.encode(P.error(e))

    # -- keeping the field in step with the world ---------------------------------

    def _sync(self, map_changed: bool = False) -> dict:
        """Give the engine the world's map and active goal where they changed; the
        fields every changing request answers with."""
        active = self.world.active_goal()
        eng = self.engine
        if active is None:
            if eng.goal is not None:
                eng.clear_goal()
        elif map_changed or active[1] != eng.goal:
            eng.update_map(blocked=self.world.blocked() if map_changed else None,
                           goal=active[1] if active[1] != eng.goal else None)
        return {"map_version": self.world.version, "converged": eng.converged, "note": eng.note}

    # -- the requests ---------------------------------------------------------------

    def _set_goal(self, req):
        return {"changed": self.world.set_goal(req["x"], req["y"]), **self._sync()}

    def _unset_goal(self, req):
        return {"changed": self.world.unset_goal(), **self._sync()}

    def _set_intermediate(self, req):
        return {"changed": self.world.set_intermediate(req["name"], req["x"], req["y"]),
                **self._sync()}

    def _unset_intermediate(self, req):
        return {"changed": self.world.unset_intermediate(req["name"]), **self._sync()}

    def _add_obstacles(self, req):
        changed = self.world.add_obstacles(self.world.mask(req.get("cells", ()), req.get("rects", ())))
        return {"changed": changed, **self._sync(map_changed=changed)}

    def _remove_obstacles(self, req):
        changed = self.world.remove_obstacles(self.world.mask(req.get("cells", ()),
                                                              req.get("rects", ())))
        return {"changed": changed, **self._sync(map_changed=changed)}

    def _set_robot(self, req):
        cell = self.world.set_robot(req["x"], req["y"], req["theta"])
        self.engine.set_robot(cell)
        return {"cell": list(cell), "converged": self.engine.converged}

    def _get_command(self, req):
        eng = self.engine
        level, vec = eng.vector()
        out = {"direction": None if vec is None else [vec[0], -vec[1]],   # rows grow down, y up
               "level": level, "focus": eng.focus, "converged": eng.converged,
               "map_version": self.world.version,
               "age": None if eng.planner is None else time.monotonic() - eng.restarted_at,
               "at_goal": eng.robot is not None and eng.robot == eng.goal}
        active = self.world.active_goal()
        out["goal"] = None if active is None else {"name": active[0], "x": active[2][0],
                                                   "y": active[2][1]}
        if vec is None:
            out["note"] = eng.why_none()
        return out

    def _get_field(self, req):
        log_v, blocked, origin = self.engine.field()
        if log_v is None:
            raise ProtocolError("no_field", f"no field yet: {self.engine.note or 'not solved yet'}")
        factor = P.field_factor(log_v.shape, self.max_frame)
        if not factor:
            raise ProtocolError("field_too_large", f"a {log_v.shape[1]}x{log_v.shape[0]} field "
                                                   f"does not fit --max-frame {self.max_frame}")
        lv, bl = P.downsample(log_v, blocked, factor)
        return {**P.pack_field(lv, bl), "origin": list(origin), "factor": factor,
                "resolution": self.world.grid.resolution * factor,
                "map_version": self.world.version, "converged": self.engine.converged}

    def _status(self, req=None):
        eng, w = self.engine, self.world
        now = time.monotonic()
        active = w.active_goal()
        return {"requests": dict(self.requests), "errors": dict(self.errors),
                "sweeps": eng.steps, "sweeps_per_second": eng.sweeps_per_second(),
                "levels": eng.levels(), "converged": eng.converged, "restarts": eng.restarts,
                "map_version": w.version, "uptime": now - self.started,
                "robot": None if w.robot is None else list(w.robot[1]),
                "goal": None if active is None else {"name": active[0], "x": active[2][0],
                                                     "y": active[2][1]},
                "intermediates": list(w.intermediates), "note": eng.note, "hosts": eng.hosts(),
                "window": None if eng.planner is None else list(eng.planner.window.origin)}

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


if __name__ == "__main__":     # the command's old module: launchers written before cli/serve
    from ..cli.serve import main
    sys.exit(main())
