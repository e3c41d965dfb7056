"""Moving AI scenario batches (docs/scenarios.md): ``harmonic-plan MAP --scen FILE``.

A scenario file is ``version 1``, then one query per line, tab-separated: bucket,
map, map width, map height, start x, start y, goal x, goal y, optimal length (octile,
no corner cutting).  The queries are answered one field per distinct goal: the goal's
``Field`` is solved once and every start of that goal descends it.  Under mpiexec
the goals are farmed out to the slaves (``mpi/farm.py``); this module is the part
that needs no MPI."""
from __future__ import annotations

import math
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import UserError

FIELDS = 9
# what a record travels as between ranks (mpi/farm.py): one float64 row a query
ROW = ("index", "found", "valid", "length", "seconds")


@dataclass(frozen=True)
class Query:
    index: int                  # its row among the file's queries, from 0
    line: int                   # its line in the file, from 1
    bucket: int
    start: tuple
    goal: tuple
    optimal: float


def _split(line: str) -> list:
    parts = line.rstrip("\r\n").split("\t")
    return parts if len(parts) == FIELDS else line.split()


def read_scen(path, grid, map_path) -> list:
    """The queries of scenario file ``path`` on ``grid`` (read from ``map_path``),
    each checked: the file's map is this map (by name and size), start and goal
    inside and free.  A bad file is a UserError naming its line."""
    path = Path(path)
    try:
        text = path.read_text(errors="replace")
    except OSError as e:
        raise UserError(f"{path}: cannot read the scenario file: {e.strerror or e}") from None
    lines = text.splitlines()
    if not lines or lines[0].split()[:1] != ["version"]:
        raise UserError(f"{path}:1: not a Moving AI scenario file (it must start with 'version 1')")
    version = lines[0].split()[1:2]
    if version and version[0] not in ("1", "1.0"):
        raise UserError(f"{path}:1: scenario version {version[0]!r}: only version 1 is read")
    want = Path(map_path).name
    queries = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        queries.append(_query(path, n, _split(line), len(queries), grid, want))
    if not queries:
        raise UserError(f"{path}: no queries after the version line")
    return queries


def _query(path, n, parts, index, grid, want) -> Query:
    where = f"{path}:{n}"
    if len(parts) != FIELDS:
        raise UserError(f"{where}: expected {FIELDS} tab-separated fields (bucket, map, width, "
                        f"height, start x, y, goal x, y, optimal length), got {len(parts)}")
    if Path(parts[1].replace("\\", "/")).name != want:
        raise UserError(f"{where}: the query is on map {parts[1]!r}, not on {want!r}")
    try:
        bucket, w, h, sx, sy, gx, gy = (int(v) for v in (parts[0], *parts[2:8]))
        optimal = float(parts[8])
    except ValueError:
        raise UserError(f"{where}: bucket, sizes and cells must be integers and the "
                        f"optimal length a number") from None
    if not (math.isfinite(optimal) and optimal >= 0):
        raise UserError(f"{where}: optimal length {parts[8]}: must be a finite number >= 0")
    if (w, h) != (grid.width, grid.height):
        raise UserError(f"{where}: the query's map is {w}x{h}, the map is "
                        f"{grid.width}x{grid.height}")
    for what, (x, y) in (("start", (sx, sy)), ("goal", (gx, gy))):
        if not grid.inside(x, y):
            raise UserError(f"{where}: {what} ({x}, {y}) is outside the {w}x{h} map")
        if grid.blocked[y, x]:
            raise UserError(f"{where}: {what} ({x}, {y}) is on a blocked cell")
    return Query(index, n, bucket, (sx, sy), (gx, gy), optimal)


def by_goal(queries) -> list:
    """[(goal, [Query])], the goals in the order the file first names them."""
    groups: dict = {}
    for q in queries:
        groups.setdefault(q.goal, []).append(q)
    return list(groups.items())


def valid_path(blocked: np.ndarray, path, start, goal) -> bool:
    """From start to goal by moves to the 8 neighbours, never on a blocked cell and
    never cutting a corner (a diagonal needs both orthogonal cells free)."""
    if not path or tuple(path[0]) != tuple(start) or tuple(path[-1]) != tuple(goal):
        return False
    for (x0, y0), (x1, y1) in zip(path, path[1:]):
        dx, dy = x1 - x0, y1 - y0
        if max(abs(dx), abs(dy)) != 1 or blocked[y1, x1]:
            return False
        if dx and dy and (blocked[y0, x1] or blocked[y1, x0]):
            return False
    return not blocked[path[0][1], path[0][0]]


def answer_goal(grid, goal, queries, options: dict) -> np.ndarray:
    """One field for ``goal``, descended from each query's start: rows of ``ROW``.
    A query's seconds are its descent and its share of the field's solve."""
    from .api import Field
    t0 = time.perf_counter()
    field = Field(grid, goal, **options)
    rows = np.zeros((len(queries), len(ROW)))
    descents = []
    for i, q in enumerate(queries):
        t = time.perf_counter()
        p = field.path_from(q.start)
        descents.append(time.perf_counter() - t)
        ok = p.arrived and valid_path(grid.blocked, p.path, q.start, q.goal)
        rows[i] = (q.index, p.arrived, ok, p.length if p.arrived else np.nan, 0.0)
    solve = time.perf_counter() - t0 - sum(descents)
    rows[:, 4] = np.asarray(descents) + solve / len(queries)
    return rows


def records(queries, rows: np.ndarray) -> list:
    """The records of ``queries`` from their rows (any order; each query once)."""
    by_index = {int(r[0]): r for r in rows}
    out = []
    for q in queries:
        r = by_index[q.index]
        found = bool(r[1])
        length = float(r[3]) if found else None
        ratio = None
        if found:
            ratio = 1.0 if q.optimal == 0 else length / q.optimal
        out.append({"index": q.index, "bucket": q.bucket, "start": list(q.start),
                    "goal": list(q.goal), "found": found, "valid": bool(r[2]),
                    "length": None if length is None else round(length, 6),
                    "optimal": q.optimal, "ratio": None if ratio is None else round(ratio, 6),
                    "seconds": round(float(r[4]), 6)})
    return out


def summary(recs: list, seconds: float, goals: int, ranks: int) -> dict:
    ratios = [r["ratio"] for r in recs if r["ratio"] is not None]
    return {"queries": len(recs), "goals": goals, "found": sum(r["found"] for r in recs),
            "valid": sum(r["valid"] for r in recs), "seconds": round(seconds, 3),
            "queries_per_second": round(len(recs) / seconds, 2) if seconds > 0 else None,
            "ratio": {"mean": round(statistics.fmean(ratios), 6) if ratios else None,
                      "median": round(statistics.median(ratios), 6) if ratios else None,
                      "max": round(max(ratios), 6) if ratios else None},
            "ranks": ranks}


CSV_COLUMNS = ("index", "bucket", "start_x", "start_y", "goal_x", "goal_y", "found", "valid",
               "length", "optimal", "ratio", "seconds")


def write(recs: list, summ: dict, fmt: str, out=None, err=None) -> None:
    """JSON lines (each record, then ``{"summary": ...}``), or CSV on ``out`` with the
    summary as one JSON line on ``err``, so that the table stays a table."""
    import json
    out, err = out or sys.stdout, err or sys.stderr
    if fmt == "csv":
        lines = [",".join(CSV_COLUMNS)]
        for r in recs:
            cells = (r["index"], r["bucket"], *r["start"], *r["goal"], int(r["found"]),
                     int(r["valid"]), r["length"], r["optimal"], r["ratio"], r["seconds"])
            lines.append(",".join("" if c is None else str(c) for c in cells))
        out.write("\n".join(lines) + "\n")
        out.flush()
        err.write(json.dumps({"summary": summ}) + "\n")
        return
    out.write("".join(json.dumps(r) + "\n" for r in recs) + json.dumps({"summary": summ}) + "\n")
    out.flush()


class Progress:
    """A bar on a terminal's stderr, redrawn at most 10 times a second; nothing at
    all where stderr is not a terminal."""

    def __init__(self, total: int, stream=None):
        self.stream = stream or sys.stderr
        self.on = bool(getattr(self.stream, "isatty", lambda: False)())
        self.total, self.done, self.drawn = total, 0, 0.0

    def add(self, n: int) -> None:
        self.done += n
        now = time.monotonic()
        if self.on and (now - self.drawn >= 0.1 or self.done >= self.total):
            self.drawn = now
            k = 30 * self.done // max(1, self.total)
            self.stream.write(f"\r[{'#' * k}{' ' * (30 - k)}] {self.done}/{self.total} queries")
            self.stream.flush()

    def close(self) -> None:
        if self.on:
            self.stream.write("\n")
            self.stream.flush()
