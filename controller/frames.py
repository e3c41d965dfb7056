"""What the controller tells observers of itself: the messages that the live view
(``spott-view``) draws and the recorder (``--record``) writes (docs/view.md).

Every message is a msgpack-able dict with ``kind`` and ``unix`` (wall-clock seconds
at this host: the one clock that the view's latency and the recording share).

- ``map``: the a-priori map, once.
- ``frame``: one a tick: the pose, the sonar ring, the rule fired, the planner's
  command, the goal, the link's counters.
- ``sonar_map``: the map database's log-odds, when they changed (at most
  ``SONAR_MAP_HZ``).
- ``planner`` and ``field`` come from ``watch.PlannerWatch``: the planner's status and
  one level's field.
"""
from __future__ import annotations

import math
import time

import numpy as np

from harmonic_mpi.service.protocol import pack_bits

SONAR_MAP_HZ = 2.0
LOGODDS_SCALE = 1 / 31.0         # int8 steps: the map database's +-4 fits in +-124


def map_message(grid) -> dict:
    """The a-priori map: its cells (bits, row-major, rows from the top), size, origin."""
    h, w = grid.blocked.shape
    return {"kind": "map", "unix": time.time(), "shape": [h, w], "resolution": grid.resolution,
            "origin": [float(grid.origin[0]), float(grid.origin[1])], "blocked": pack_bits(grid.blocked)}


def unix_at(now: float) -> float:
    """The wall-clock time of monotonic instant ``now``: a tick's messages carry the
    instant its ``t`` counts from, not the later moment they were built (a recording's
    log times and the ticks' t then keep one clock under load)."""
    return time.time() - (time.monotonic() - now)


def sonar_map_message(mapdb, t: float, unix: float | None = None) -> dict:
    """The map database's log-odds as int8 (times LOGODDS_SCALE gives log-odds) and the
    cells it counts as found obstacles; ``unix``: the wall-clock time of ``t``."""
    q = np.clip(np.rint(mapdb.logodds / LOGODDS_SCALE), -127, 127).astype(np.int8)
    return {"kind": "sonar_map", "unix": time.time() if unix is None else unix, "t": round(t, 3),
            "shape": [mapdb.h, mapdb.w], "resolution": mapdb.res, "origin": list(mapdb.origin),
            "scale": LOGODDS_SCALE, "logodds": q.tobytes(), "found": pack_bits(mapdb.found),
            "updates": mapdb.updates}


def unpack_logodds(msg) -> np.ndarray:
    h, w = msg["shape"]
    return np.frombuffer(msg["logodds"], dtype=np.int8).reshape(h, w) * float(msg["scale"])


def _num(v):
    return None if v is None or not math.isfinite(v) else round(float(v), 4)


def frame_message(ctl, now: float, rule, v: float, w: float) -> dict:
    """One tick of controller ``ctl``, after its rule was selected."""
    tele = ctl.tele
    cmd = ctl.command or {}
    state = ctl.last_state or {}
    return {
        "kind": "frame", "unix": unix_at(now), "seq": ctl.ticks, "t": round(now - ctl.t0, 3),
        "tele_unix": ctl.tele_unix, "robot_t": None if tele is None else tele.get("t"),
        "robot_unix": _num(tele.get("unix")) if tele is not None and isinstance(tele.get("unix"), (int, float)) else None,
        "pose": None if tele is None else [round(c, 4) for c in tele["pose"]],
        "v": round(v, 4), "w": round(w, 4),
        "robot_v": None if tele is None else tele.get("v"),
        "sonar": None if tele is None else [round(r, 3) for r in tele["sonar"]],
        "bearings": [round(b, 4) for b in ctl.bearings],
        "echoes": [bool(e) for e in ctl.sonar.echoes],       # readings the map does not explain
        "mount_radius": ctl.mount_radius, "radius": ctl.footprint,
        "rule": rule.name, "action": rule.do,
        "state": {k: (_num(x) if isinstance(x, float) else x) for k, x in state.items()},
        "command": None if not cmd else {
            "direction": cmd.get("direction"), "level": cmd.get("level"),
            "focus": cmd.get("focus"), "converged": cmd.get("converged"),
            "goal": cmd.get("goal"), "age": cmd.get("age")},
        "goal": list(ctl.goal), "obstacles": [list(r) for r in ctl.user_rects],
        "collisions": ctl.run_stats.collisions, "distance_m": round(ctl.run_stats.distance, 3),
        "link": {"telemetry_accepted": ctl.codec.stats["accepted"],
                 "telemetry_rejected": sum(n for k, n in ctl.codec.stats.items() if k != "accepted"),
                 "commands": ctl.run_stats.commands, "send_errors": ctl.run_stats.send_errors,
                 "planner_up": ctl.link.up, "planner_resends": ctl.link.resends,
                 "planner_reconnects": ctl.link.reconnects},
    }
