"""The room graph (the global planner): a graph of rooms and hallway portions joined by doorways.

Nodes are regions of free cells (rooms, pieces of hallway); arcs are access ways,
each with its doorway cells.  The graph is loaded from a JSON/YAML file or
extracted from an occupancy grid (doorway detection).  Dijkstra runs over the
doorways (waypoints); ``project_goal`` turns a far goal into goal cells on the
border of the local window where the route leaves it.
"""
from __future__ import annotations

import heapq
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import MapError, UserError
from .estimate import chamfer
from .problem import Problem, components


@dataclass
class Door:
    rooms: tuple            # (room id, room id)
    cells: list             # [(x, y), ...] doorway cells

    @property
    def centre(self) -> tuple:
        c = np.asarray(self.cells, dtype=float).mean(axis=0)
        return float(c[0]), float(c[1])


@dataclass
class RoomGraph:
    labels: np.ndarray                  # room id per cell, -1 where blocked or unassigned
    names: dict = field(default_factory=dict)
    doors: list = field(default_factory=list)

    def room_of(self, x: int, y: int) -> int:
        h, w = self.labels.shape
        if not (0 <= x < w and 0 <= y < h) or self.labels[y, x] < 0:
            raise UserError(f"cell ({x}, {y}) lies in no room of the graph")
        return int(self.labels[y, x])

    # -- planning ------------------------------------------------------------------

    def route(self, start, goal):
        """Shortest sequence of doorways from ``start`` to ``goal`` (cells), by
        Dijkstra over start, goal and door centres, edges inside shared rooms.
        Returns (rooms visited, waypoints [start, door centres..., goal]), or None."""
        a, b = self.room_of(*start), self.room_of(*goal)
        points = [tuple(map(float, start)), tuple(map(float, goal))] + [d.centre for d in self.doors]
        rooms_of = [{a}, {b}] + [set(d.rooms) for d in self.doors]
        dist = [math.inf] * len(points)
        prev = [None] * len(points)
        dist[0] = 0.0
        heap = [(0.0, 0)]
        while heap:
            d, i = heapq.heappop(heap)
            if d > dist[i]:
                continue
            if i == 1:
                break
            for j in range(1, len(points)):
                if j != i and rooms_of[i] & rooms_of[j]:
                    nd = d + math.dist(points[i], points[j])
                    if nd < dist[j]:
                        dist[j], prev[j] = nd, i
                        heapq.heappush(heap, (nd, j))
        if not math.isfinite(dist[1]):
            return None
        chain = [1]
        while chain[-1] != 0:
            chain.append(prev[chain[-1]])
        chain.reverse()
        rooms = [a]
        for i in chain[1:-1]:
            rooms.append(next(r for r in rooms_of[i] if r != rooms[-1]))
        return rooms, [points[i] for i in chain]

    # -- files ---------------------------------------------------------------------

    def to_dict(self) -> dict:
        return {"rooms": [{"id": int(r), "name": self.names.get(int(r), f"room {r}"),
                           "cells": [[int(x), int(y)] for y, x in zip(*np.nonzero(self.labels == r))]}
                          for r in sorted(set(np.unique(self.labels)) - {-1})],
                "doors": [{"between": [int(a), int(b)], "cells": [[int(x), int(y)] for x, y in d.cells]}
                          for d in self.doors for a, b in [d.rooms]]}

    def save(self, path):
        Path(path).write_text(json.dumps(self.to_dict()))


def load_graph(path, shape) -> RoomGraph:
    """A room graph from JSON or YAML: ``rooms: [{id, name, cells | rects}]`` (cells
    [[x, y], ...] or rectangles [[x0, y0, x1, y1], ...], end exclusive) and
    ``doors: [{between: [id, id], cells: [[x, y], ...]}]``."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise MapError(f"{p}: cannot read the room graph: {e.strerror or e}") from None
    try:
        if p.suffix.lower() in (".yaml", ".yml"):
            import yaml
            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except Exception as e:                                  # yaml and json errors alike
        raise MapError(f"{p}: not valid {p.suffix.lstrip('.') or 'JSON'}: {str(e).splitlines()[0]}") from None
    h, w = shape
    labels = np.full((h, w), -1, dtype=np.int64)
    names, doors = {}, []
    try:
        for room in data["rooms"]:
            rid = int(room["id"])
            names[rid] = str(room.get("name", f"room {rid}"))
            for x, y in _room_cells(room):
                if not (0 <= x < w and 0 <= y < h):
                    raise MapError(f"{p}: room {rid} has cell ({x}, {y}) outside the {w}x{h} map")
                labels[y, x] = rid
        for door in data.get("doors", []):
            a, b = (int(v) for v in door["between"])
            if a not in names or b not in names:
                raise MapError(f"{p}: a door joins unknown rooms {a} and {b}")
            doors.append(Door((a, b), [(int(x), int(y)) for x, y in door["cells"]]))
    except MapError:
        raise
    except (KeyError, TypeError, ValueError) as e:
        raise MapError(f"{p}: malformed room graph ({type(e).__name__}: {e})") from None
    return RoomGraph(labels, names, doors)


def _room_cells(room):
    if "cells" in room:
        return [(int(x), int(y)) for x, y in room["cells"]]
    out = []
    for x0, y0, x1, y1 in room["rects"]:
        out += [(x, y) for y in range(int(y0), int(y1)) for x in range(int(x0), int(x1))]
    return out


# ------------------------------------------------------------------ extraction

def extract_graph(blocked: np.ndarray, door_width: float = 3.0, min_room: int = 12) -> RoomGraph:
    """Rooms and doorways from an occupancy grid.  Cells with clearance above half a
    doorway form room cores (doorways are too narrow to hold any); every free cell
    joins the nearest core by a flood over free space; a doorway is where two
    regions touch."""
    free = ~np.asarray(blocked, dtype=bool)
    clearance = chamfer(~free)
    cores = free & (clearance > (door_width + 1.0) / 2.0)   # a doorway centre sits at (w+1)/2
    labels = np.full(free.shape, -1, dtype=np.int64)
    rid = 0
    for comp in components(cores):
        if comp.sum() >= min_room:
            labels[comp] = rid
            rid += 1
    labels = _grow(labels, free)
    return RoomGraph(labels, {r: f"room {r}" for r in range(rid)}, _doors(labels))


def _grow(labels, free):
    """Breadth-first from every core at once: each free cell takes the nearest core."""
    h, w = labels.shape
    out = labels.copy()
    frontier = list(zip(*np.nonzero(out >= 0)))
    while frontier:
        nxt = []
        for y, x in frontier:
            for dy, dx in ((0, 1), (1, 0), (0, -1), (-1, 0)):
                a, b = y + dy, x + dx
                if 0 <= a < h and 0 <= b < w and free[a, b] and out[a, b] < 0:
                    out[a, b] = out[y, x]
                    nxt.append((a, b))
        frontier = nxt
    return out


def _doors(labels):
    pairs = {}
    for (dy, dx) in ((0, 1), (1, 0)):
        a = labels[:labels.shape[0] - dy, :labels.shape[1] - dx]
        b = labels[dy:, dx:]
        touch = (a >= 0) & (b >= 0) & (a != b)
        for y, x in zip(*np.nonzero(touch)):
            key = tuple(sorted((int(a[y, x]), int(b[y, x]))))
            pairs.setdefault(key, set()).update({(int(x), int(y)), (int(x + dx), int(y + dy))})
    return [Door(k, sorted(v)) for k, v in sorted(pairs.items())]


# ------------------------------------------------------------------ projection

def _reach_in_window(blocked, window, start):
    """Free cells of the window connected to ``start`` by paths inside the window."""
    x0, y0, ww, wh = window
    sub = blocked[y0:y0 + wh, x0:x0 + ww]
    sx, sy = start[0] - x0, start[1] - y0
    if not (0 <= sx < sub.shape[1] and 0 <= sy < sub.shape[0]) or sub[sy, sx]:
        return np.zeros(sub.shape, dtype=bool)
    return Problem.build(sub, [(sx, sy)]).reach


def project_goal(graph: RoomGraph, blocked: np.ndarray, window, start, goal, spread: float = 2.0):
    """Goal cells for a local field over ``window`` = (x0, y0, w, h).  A goal inside
    the window is itself; otherwise the route's polyline is followed to where it
    first leaves the window, and the free border cells of the window within
    ``spread`` cells of that exit point (and in its room) become the goal; only
    border cells that ``start`` reaches inside the window count, and where none
    is near, the nearest such cell."""
    x0, y0, ww, wh = window
    inside = lambda x, y: x0 <= x < x0 + ww and y0 <= y < y0 + wh   # noqa: E731
    if inside(*goal):
        return [tuple(goal)]
    found = graph.route(start, goal)
    if found is None:
        return []
    _, pts = found
    exit_pt = None
    for p, q in zip(pts, pts[1:]):
        n = max(2, int(math.ceil(math.dist(p, q) * 4)))
        for t in np.linspace(0.0, 1.0, n + 1):
            x, y = p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])
            if not inside(round(x), round(y)):
                exit_pt = (x, y)
                break
            last = (round(x), round(y))
        if exit_pt is not None:
            break
    border = [(x, y) for x in range(x0, x0 + ww) for y in (y0, y0 + wh - 1)] + \
             [(x, y) for y in range(y0 + 1, y0 + wh - 1) for x in (x0, x0 + ww - 1)]
    h, w = blocked.shape
    # only border cells the start reaches inside the window: the local field's goal
    # must be reachable in the local field
    reach = _reach_in_window(blocked, (x0, y0, ww, wh), start)
    border = [(x, y) for x, y in border if 0 <= x < w and 0 <= y < h and not blocked[y, x]
              and reach[y - y0, x - x0]]
    if not border:
        return []
    room = graph.labels[last[1], last[0]]
    near = [c for c in border if math.dist(c, last) <= spread and graph.labels[c[1], c[0]] == room]
    return near or [min(border, key=lambda c: math.dist(c, last))]
