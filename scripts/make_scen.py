"""A Moving AI scenario file for any map: queries drawn at random, with their
optimal lengths from a Dijkstra of its own (octile moves, no corner cutting, as the
Moving AI benchmarks define them).  Moving AI's own .scen files are not bundled.

    python scripts/make_scen.py MAP --out FILE.scen [--queries N] [--goals G] [--seed S]

Each of G goals is a free cell of the map's largest connected region; each query
pairs one of them with a start drawn from the same region, so every query has a
path.  One Dijkstra per goal gives the optimal length of all its starts.  The
bucket is floor(optimal / 4), as in Moving AI's files.  The map column holds the
map's file name, as ``harmonic-plan --scen`` checks it."""
from __future__ import annotations

import argparse
import heapq
import math
import sys
from pathlib import Path

import numpy as np

from harmonic_mpi.errors import UserError
from harmonic_mpi.maps import load_map

PROG = "make_scen"
SQRT2 = math.sqrt(2.0)
MOVES = [(1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0),
         (1, 1, SQRT2), (1, -1, SQRT2), (-1, 1, SQRT2), (-1, -1, SQRT2)]


def octile_dijkstra(blocked: np.ndarray, goal) -> np.ndarray:
    """The shortest octile distance from every cell to ``goal`` = (x, y); inf where
    none.  A diagonal step needs both of its orthogonal cells free."""
    h, w = blocked.shape
    dist = np.full((h, w), np.inf)
    gx, gy = goal
    dist[gy, gx] = 0.0
    heap = [(0.0, gx, gy)]
    free = ~blocked
    while heap:
        d, x, y = heapq.heappop(heap)
        if d > dist[y, x]:
            continue
        for dx, dy, cost in MOVES:
            nx, ny = x + dx, y + dy
            if not (0 <= nx < w and 0 <= ny < h) or not free[ny, nx]:
                continue
            if dx and dy and not (free[y, nx] and free[ny, x]):
                continue
            nd = d + cost
            if nd < dist[ny, nx]:
                dist[ny, nx] = nd
                heapq.heappush(heap, (nd, nx, ny))
    return dist


def largest_region(blocked: np.ndarray) -> np.ndarray:
    """The free cells of the largest region connected by legal moves (a diagonal
    joins only what two orthogonal steps join, so 4-connected regions)."""
    from harmonic_mpi.problem import components
    best = max(components(~blocked), key=lambda c: int(c.sum()), default=None)
    if best is None:
        raise UserError("the map has no free cell")
    return best


def make(blocked: np.ndarray, queries: int, goals: int, seed: int) -> list:
    """[(bucket, start, goal, optimal)] drawn as the module doc says."""
    rng = np.random.default_rng(seed)
    region = np.argwhere(largest_region(blocked))            # (y, x) rows
    if len(region) < 2:
        raise UserError("the largest free region has fewer than 2 cells")
    picks = rng.choice(len(region), size=min(goals, len(region)), replace=False)
    out = []
    per_goal = np.full(len(picks), queries // len(picks))
    per_goal[: queries % len(picks)] += 1
    for (gy, gx), n in zip(region[picks], per_goal):
        dist = octile_dijkstra(blocked, (int(gx), int(gy)))
        for sy, sx in region[rng.choice(len(region), size=int(n))]:
            d = float(dist[sy, sx])
            out.append((int(d // 4), (int(sx), int(sy)), (int(gx), int(gy)), d))
    return out


def write_scen(path: Path, map_name: str, shape, rows) -> None:
    h, w = shape
    lines = ["version 1"] + [f"{b}\t{map_name}\t{w}\t{h}\t{s[0]}\t{s[1]}\t{g[0]}\t{g[1]}\t{d:.8f}"
                             for b, s, g, d in rows]
    path.write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    ap.add_argument("map")
    ap.add_argument("--out", required=True, metavar="FILE.scen")
    ap.add_argument("--queries", type=int, default=1000, metavar="N")
    ap.add_argument("--goals", type=int, default=50, metavar="G")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    try:
        if args.queries < 1 or args.goals < 1:
            raise UserError("--queries and --goals must be at least 1")
        grid = load_map(args.map)
        rows = make(grid.blocked, args.queries, args.goals, args.seed)
        write_scen(Path(args.out), Path(args.map).name, grid.blocked.shape, rows)
    except UserError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    except OSError as e:
        print(f"{PROG}: error: {args.out}: cannot write: {e.strerror or e}", file=sys.stderr)
        return 1
    print(f"{PROG}: {len(rows)} queries over {len(set(r[2] for r in rows))} goals in {args.out}",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
