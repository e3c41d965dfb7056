"""The controller's observers (docs/view.md, docs/recording.md): the views on its
``--ui`` endpoint and the ``--record`` file get the same messages each tick
(``frames.py``); a view's goal or obstacle comes back here, is checked as the
planner would check it, and acts through the controller's own planner messages.
"""
from __future__ import annotations

import math
import sys
import time

from harmonic_mpi.errors import UserError

from . import frames

MAX_VIEW_OBSTACLES = 64


class Observers:
    """The views' endpoint, the recorder and the recorder's planner watcher of one
    controller ``ctl``; false when there are none (then a tick builds no message)."""

    def __init__(self, ctl, ui: str | None = None, record: str | None = None, curve=None,
                 foxglove: str | None = None):
        self.ctl = ctl
        self.ui = self.recorder = self.live = self.watch = None
        self.sinks = []
        self.sonar_map_at, self.sonar_map_updates = -1.0, -1
        if ui:
            from .ui import UiSocket
            self.ui = UiSocket(ctl.ctx, ui)
            self.sinks.append(self.ui)
        if record:
            from .record import InThread, Recorder
            try:
                self.recorder = InThread(Recorder(record))
            except OSError as e:
                self.close()
                raise UserError(f"--record {record}: {e.strerror or e}") from None
            self.sinks.append(self.recorder)
        if foxglove:
            from .live_link import LiveLink
            try:
                self.live = LiveLink(ctl.ctx, foxglove, ctl.args.planner,
                                     (ctl.args.curve_server_key, ctl.args.curve_client_key))
            except UserError:
                self.close()                     # the recording made already, closed
                raise
            except OSError as e:
                self.close()
                raise UserError(f"--foxglove {foxglove}: {e.strerror or e}") from None
            self.sinks.append(self.live)
            self.live_url = self.live.url
        if record:
            from .watch import PlannerWatch
            # a recording needs less than a live page: fewer requests, less to convert
            # (the live bridge asks the planner itself: controller/foxglove_bridge.py)
            self.watch = PlannerWatch(ctl.args.planner, curve=curve, status_hz=2.0, field_hz=1.0,
                                      pyramid_s=5.0)

    def __bool__(self) -> bool:
        return bool(self.sinks)

    def start(self):
        """At the loop's start: the ready line (spott-demo and users read the endpoint)
        and the map, the recording's first message."""
        if self.ui is not None:
            print(f"spott-controller: views at {self.ui.endpoint}", file=sys.stderr, flush=True)
        if self.live is not None:
            print(f"spott-controller: foxglove at {self.live_url}", file=sys.stderr, flush=True)
        if self.recorder is not None:         # the live bridge has it with its subscription
            self.recorder.send(frames.map_message(self.ctl.grid))

    def publish(self, now, rule, v, w):
        """This tick's messages, to every sink."""
        ctl, db = self.ctl, self.ctl.mapdb
        out = [frames.frame_message(ctl, now, rule, v, w)]
        if db.updates != self.sonar_map_updates and now - self.sonar_map_at >= 1 / frames.SONAR_MAP_HZ:
            self.sonar_map_at, self.sonar_map_updates = now, db.updates
            out.append(frames.sonar_map_message(db, now - ctl.t0, frames.unix_at(now)))
        if self.watch is not None:
            out += self.watch.take(ctl.tele["pose"] if ctl.tele else None,
                                   level=(ctl.command or {}).get("level"))
        for msg in out:
            for sink in self.sinks:
                sink.send(msg)

    def snapshot(self) -> dict:
        """What a view that subscribes now needs first: the map, the state so far."""
        ctl = self.ctl
        return {"map": frames.map_message(ctl.grid),
                "sonar_map": frames.sonar_map_message(ctl.mapdb, time.monotonic() - ctl.t0),
                "trajectory": ctl.trajectory, "goals": list(ctl.goals),
                "started_unix": ctl.started_unix}

    # -- steering -------------------------------------------------------------------

    def steer(self, now):
        """The views' requests since the last tick, each answered."""
        if self.ui is not None:
            for peer, req in self.ui.poll(self.snapshot):
                self._steer(now, peer, req)
        if self.live is not None:
            self.live.poll(self.snapshot)

    def _steer(self, now, peer, req):
        """A view's request, checked as the planner would, acted on through the
        controller's own planner messages; a bad one is answered and changes nothing."""
        ctl = self.ctl
        try:
            if req["type"] == "set_goal":
                x, y = self._point(req, "x", "y")
                c = ctl.mapdb.cell(x, y)
                if ctl.mapdb.blocked[c[1], c[0]]:
                    raise UserError(f"({x:g}, {y:g}) is on a blocked cell")
                ctl.set_goal(x, y, now)
                self.ui.reply(peer, req, goal=[x, y])
                return
            rect = req.get("rect")
            if not isinstance(rect, list) or len(rect) != 4:
                raise UserError("rect must be [x0, y0, x1, y1] (metres)")
            x0, y0 = self._point({"x": rect[0], "y": rect[1]}, "x", "y")
            x1, y1 = self._point({"x": rect[2], "y": rect[3]}, "x", "y")
            r = [min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1)]
            if req["type"] == "remove_obstacle":
                if not ctl.remove_rect(r, now):
                    raise UserError(f"no obstacle {r} from a view is held")
            elif r not in ctl.user_rects:        # a resent request adds nothing more
                if len(ctl.user_rects) >= MAX_VIEW_OBSTACLES:
                    raise UserError(f"at most {MAX_VIEW_OBSTACLES} obstacles from views")
                ctl.add_rect(r, now)
            self.ui.reply(peer, req, rect=r)
        except UserError as e:
            self.ui.reply_error(peer, req, "bad_value", str(e))

    def _point(self, req, kx, ky):
        try:
            x, y = float(req[kx]), float(req[ky])
        except (KeyError, TypeError, ValueError):
            raise UserError(f"{kx} and {ky} must be numbers") from None
        g = self.ctl.grid
        (ox, oy), r = g.origin, g.resolution
        if not (math.isfinite(x) and math.isfinite(y)
                and ox <= x < ox + g.width * r and oy <= y < oy + g.height * r):
            raise UserError(f"({x:g}, {y:g}) is outside the map")
        return x, y

    def live_summary(self) -> dict | None:
        """What ``--foxglove`` sent (after ``close``): each topic's messages converted
        for a viewer, those the bridge lost by reading too slowly, and those its
        server's send failed on."""
        return None if self.live is None else self.live.summary()

    def close(self):
        if self.watch is not None:
            self.watch.close()
        for sink in self.sinks:
            try:
                sink.close()
            except OSError as e:
                print(f"spott-controller: {type(sink).__name__}: {e}", file=sys.stderr)
        self.sinks = []
