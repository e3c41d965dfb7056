"""bench_anytime's events replayed against the planner service, as a controller sees
them: ``harmonic-planner`` in one process and under ``mpiexec -n P``, over its
ZeroMQ socket, on the same states (``harmonic_mpi.scenarios.make_scenario``).

Per event the client moves the robot (``set_robot``, not timed), then at t = 0 sends
the change (``add_obstacles`` with the new block's cells, or ``set_goal``: a cold
restart) and asks ``get_command`` back to back until the reply says ``converged``
(or a cap).  ``first_correct_s``: the first reply whose direction lies within 10
degrees of the converged reply's; ``finest_converged_s``: the first converged
reply.  Both are client wall times, so they include the request round trips.
"""
from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np

from controller.launch import start_planner
from harmonic_mpi.scenarios import AGREE_DEGREES, LEVELS, TOL, field_vector

CAP_S = 20.0                   # per event: the replies stop here if the field never converges
START_TIMEOUT = 120.0          # the service's start (mpiexec, kernels from the cache)


def _world(shape, cell):
    """The centre of cell (x, y) in metres: resolution 1, origin (0, 0) (docs/protocol.md)."""
    return {"x": cell[0] + 0.5, "y": shape[0] - 1 - cell[1] + 0.5}


def _angle(a, b):
    if a is None or b is None:
        return None
    c = max(-1.0, min(1.0, a[0] * b[0] + a[1] * b[1]))
    return math.degrees(math.acos(c))


def _until_converged(c, t0):
    """get_command back to back from t0 until converged or CAP_S: (t, reply) each."""
    replies = []
    while True:
        r = c.request("get_command")
        replies.append((time.perf_counter() - t0, r))
        if r["converged"] or replies[-1][0] > CAP_S:
            return replies


def _score(replies, state) -> dict:
    final = replies[-1][1]
    ref = final["direction"] if final["converged"] else None
    first = next((t for t, r in replies if ref is not None
                  and (_angle(r["direction"], ref) or 181.0) <= AGREE_DEGREES), None)
    conv = next((t for t, r in replies if r["converged"]), None)
    # the converged service field against the single-level direct solve of the state
    v = field_vector(state["problem"], state["log_v"], tuple(state["robot"]))
    direct = None if v is None else [float(v[0]), -float(v[1])]       # world frame: y up
    levels = [r["level"] for _, r in replies]
    return {"first_correct_s": first, "finest_converged_s": conv, "replies": len(replies),
            "first_reply_s": replies[0][0], "converged": bool(final["converged"]),
            "first_level": levels[0], "levels_used": sorted({k for k in levels if k is not None}),
            "vs_direct_degrees": _angle(ref, direct)}


def _changed_cells(before, after, shape):
    ys, xs = np.nonzero(after & ~before)
    return [[float(x) + 0.5, float(shape[0] - 1 - y) + 0.5] for x, y in zip(xs, ys)]


def replay_service(states, ranks: int, levels: int = LEVELS, extra=()) -> dict:
    """Replay ``states`` against one harmonic-planner (``ranks`` > 1: under mpiexec);
    one record per event, or {"error": ...} when the service would not start."""
    shape = states[0]["blocked"].shape
    with tempfile.TemporaryDirectory(prefix="service_replay-") as tmp:
        path = Path(tmp) / "window.npy"
        np.save(path, states[0]["blocked"].astype(np.uint8))
        try:
            planner = start_planner(["--map", str(path), "--resolution", "1", "--levels", str(levels),
                                     "--tol", str(TOL), *extra], ranks=ranks, timeout=START_TIMEOUT,
                                    prog="bench_anytime")
        except Exception as e:                      # LaunchError and the like: a line in the JSON
            return {"error": f"the service did not start: {e}"}
        records = []
        try:
            with planner.client(timeout=CAP_S, retries=1) as c:
                for n, st in enumerate(states):
                    c.request("set_robot", theta=0.0, **_world(shape, st["robot"]))
                    if n == 0 or st["kind"] == "goal":
                        kind = "initial" if n == 0 else "goal"
                        t0 = time.perf_counter()
                        c.request("set_goal", **_world(shape, st["goal"]))
                    else:
                        kind = st["kind"]
                        cells = _changed_cells(states[n - 1]["blocked"], st["blocked"], shape)
                        t0 = time.perf_counter()
                        c.request("add_obstacles", cells=cells)
                    rec = {"event": n, "kind": kind, "robot": list(st["robot"]), "goal": list(st["goal"])}
                    rec.update(_score(_until_converged(c, t0), st))
                    records.append(rec)
                status = c.request("status")
        finally:
            planner.stop()
    return {"ranks": ranks, "events": records, "solver": status.get("solver"),
            "summary": summarise(records)}


def summarise(records) -> dict:
    """Max and median over the changes, and over the cold goal changes alone."""
    def stat(key, kinds):
        vals = [r[key] for r in records if r["kind"] in kinds]
        if not vals or any(v is None for v in vals):
            return {"max_s": None, "median_s": None}
        return {"max_s": max(vals), "median_s": float(np.median(vals))}
    changes = ("obstacle", "goal")
    return {"first_correct": stat("first_correct_s", changes),
            "finest_converged": stat("finest_converged_s", changes),
            "cold_goal_first_correct": stat("first_correct_s", ("goal",)),
            "initial": next(({k: r[k] for k in ("first_correct_s", "finest_converged_s")}
                             for r in records if r["kind"] == "initial"), None)}
