"""The planner as observers see it: its status, its levels' fields and the descent
path from the robot, polled in a thread of its own (docs/view.md).

``PlannerWatch`` owns its own socket and timeouts, apart from the controller's
control link, so that a slow ``get_field`` never delays a trajectory command.  The
steering level's field is fetched at ``field_hz``, the other levels of the pyramid
in turn every ``pyramid_s``, the status at ``status_hz``.  ``take(pose)`` hands the
owner what arrived since, as ``frames``-style messages (``planner``, ``field``,
``path``), and gives the thread the pose for the next descent path.
"""
from __future__ import annotations

import math
import threading
import time
from collections import deque

import numpy as np

from harmonic_mpi.service import protocol as P
from harmonic_mpi.service.client import ClientError, PlannerClient

MAX_PATH = 2000                 # steps of the descent path at most
BACKLOG = 64                    # messages kept for a slow owner (the oldest go)
STATUS_KEYS = ("sweeps", "sweeps_per_second", "levels", "converged", "restarts", "map_version",
               "robot", "goal", "intermediate_goals", "note", "window", "hosts", "balance",
               "uptime", "map", "rounds")


NEIGHBOURS = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]


def descent(log_v, blocked, start, max_steps=MAX_PATH) -> list:
    """Cells (x, y) from ``start`` up the field to its top (log V = 0, the goal):
    each step to the 8-neighbour with the highest log V, while that is higher.  A
    harmonic field has no local maximum but the goal, so the path ends there unless
    the start is cut off (log V = -inf) or the field is still far from converged.
    Each cell's best step is found for the whole grid at once (numpy), so that the
    walk itself is a few list lookups: the thread holds the GIL only briefly."""
    h, w = log_v.shape
    x, y = start
    if not (0 <= x < w and 0 <= y < h) or blocked[y, x] or not np.isfinite(log_v[y, x]):
        return []
    pad = np.full((h + 2, w + 2), -np.inf)
    pad[1:-1, 1:-1] = np.where(blocked, -np.inf, log_v)
    best, step = pad[1:-1, 1:-1].copy(), np.full((h, w), -1, dtype=np.int8)
    for k, (dy, dx) in enumerate(NEIGHBOURS):       # the first strictly higher wins ties
        nb = pad[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
        higher = nb > best
        best[higher], step[higher] = nb[higher], k
    out = [(x, y)]
    for _ in range(max_steps):
        k = step[y, x]
        if k < 0 or log_v[y, x] >= 0.0:
            break
        y, x = y + NEIGHBOURS[k][0], x + NEIGHBOURS[k][1]
        out.append((int(x), int(y)))
    return out


def field_path(field: dict, map_info: dict, pose) -> list:
    """The descent path, world metres, from ``pose`` on a ``field`` message."""
    log_v, blocked = P.unpack_field(field)
    H = map_info["shape"][0]
    res, (ox, oy) = map_info["resolution"], map_info["origin"]
    f, (x0, y0) = field["factor"], field["origin"]
    cx = int(math.floor((pose[0] - ox) / res))
    cy = H - 1 - int(math.floor((pose[1] - oy) / res))
    cells = descent(log_v, blocked, ((cx - x0) // f, (cy - y0) // f))
    # a field cell is f x f map cells: its centre
    return [[round(ox + (x0 + (i + 0.5) * f) * res, 4), round(oy + (H - (y0 + (j + 0.5) * f)) * res, 4)]
            for i, j in cells]


class PlannerWatch:
    def __init__(self, endpoint: str, curve=None, status_hz: float = 4.0, field_hz: float = 2.0,
                 pyramid_s: float = 2.0, timeout: float = 1.0, context=None, wants=None):
        self.endpoint, self.curve, self.context = endpoint, curve, context
        # wants(level, steering): is that level's field to be asked for now?  (A live
        # server wants only what a viewer would see: ``LiveServer.wants_field``)
        self.wants = wants or (lambda level, steering: True)
        self.periods = {"status": 1 / status_hz, "field": 1 / field_hz, "pyramid": pyramid_s}
        self.timeout = timeout
        self.out = deque(maxlen=BACKLOG)
        self.lock = threading.Lock()
        self.pose = None
        self.level = 0                      # the steering level (the owner says which)
        self.stats = {"requests": 0, "timeouts": 0, "errors": 0}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="planner-watch", daemon=True)
        self._thread.start()

    # -- the owner's side --------------------------------------------------------------

    def take(self, pose=None, level=None) -> list:
        """What arrived since the last call; ``pose`` (x, y, theta) and the steering
        ``level`` go to the thread for the next fetches."""
        with self.lock:
            if pose is not None:
                self.pose = tuple(pose)
            if level is not None:
                self.level = int(level)
            out = list(self.out)
            self.out.clear()
        return out

    def close(self, timeout: float = 2.0):
        self._stop.set()
        self._thread.join(timeout)

    # -- the thread --------------------------------------------------------------------

    def _put(self, msg):
        with self.lock:
            self.out.append(msg)

    def _ask(self, client, kind, **fields):
        self.stats["requests"] += 1
        try:
            return client.request(kind, **fields)
        except ClientError as e:
            self.stats["timeouts" if "no reply" in str(e) else "errors"] += 1
            return None

    def _run(self):
        try:
            client = PlannerClient(self.endpoint, timeout=self.timeout, retries=1,
                                   curve=self.curve, context=self.context)
        except Exception as e:          # a bad endpoint: the owner sees it in the messages
            self._put({"kind": "planner", "unix": time.time(), "status": None, "error": str(e)})
            return
        due = {k: 0.0 for k in self.periods}
        map_info, levels, next_pyramid = None, 0, 0
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now >= due["status"]:
                    due["status"] = now + self.periods["status"]
                    st = self._ask(client, "status")
                    msg = {"kind": "planner", "unix": time.time(),
                           "status": None if st is None else {k: st.get(k) for k in STATUS_KEYS}}
                    if st is None:
                        msg["error"] = f"no reply from {self.endpoint}"
                    else:
                        map_info, levels = st.get("map"), len(st.get("levels") or [])
                    self._put(msg)
                with self.lock:
                    level, pose = min(self.level, max(levels - 1, 0)), self.pose
                wanted = []
                if levels and now >= due["field"]:
                    due["field"] = now + self.periods["field"]
                    wanted.append(level)
                if levels > 1 and now >= due["pyramid"]:
                    # the other levels one at a time, so that each fetch stays short
                    due["pyramid"] = now + self.periods["pyramid"] / (levels - 1)
                    next_pyramid = (next_pyramid + 1) % levels
                    if next_pyramid == level:
                        next_pyramid = (next_pyramid + 1) % levels
                    wanted.append(next_pyramid)
                for k in [k for k in wanted if self.wants(k, k == level)]:
                    f = self._ask(client, "get_field", level=k)
                    if f is None:
                        continue
                    msg = {"kind": "field", "unix": time.time(),
                           **{key: f[key] for key in ("level", "shape", "origin", "factor", "resolution",
                                                      "log_v", "blocked", "converged", "map_version")}}
                    self._put(msg)
                    if k == level and pose is not None and map_info is not None:
                        self._put({"kind": "path", "unix": time.time(), "level": k,
                                   "from": [round(c, 4) for c in pose[:2]],
                                   "points": field_path(msg, map_info, pose)})
                self._stop.wait(max(0.005, min(due.values()) - time.monotonic()))
        finally:
            client.close()
