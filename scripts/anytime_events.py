"""bench_anytime's ``events`` and ``targets`` sections: map changes replayed on the
planning windows with ``AnytimePlanner(levels=3)`` and each level solver, the time
from each change to the first correct trajectory vector and to the finest level's
convergence, each window's coarse agreement, and the planner state kept for the
figure (``--png``)."""
from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

import numpy as np

from anytime_common import (ESTIMATE_PAIR_DISTANCE, EVENTS_FULL, EVENTS_QUICK, PAIR_DISTANCE,
                            QUICK_WINDOWS, SOLVERS, WINDOWS, fmt, load_blocked, load_window,
                            warm_up_planner)
from benchlib import DEFAULT_MAPS, log
from harmonic_mpi.scenarios import (  # the scenarios and their replay, as the tests use them
    AGREE_DEGREES, CONVERGED_TARGET_S, CORRECT_TARGET_S, GOAL_MOVE_DISTANCE, GOAL_ROBOT_DISTANCE,
    LEVELS, OBSTACLE_SIDE, ROBOT_ADVANCE, TOL, make_scenario, pick_pair, replay, summarise_events)

FIGURE_WINDOW = "den520d-256"
RBGS_CAP_S = {False: 60.0, True: 20.0}       # wall cap per event, by --quick
DIRECT_CAP_S = 20.0


# ---------------------------------------------------------------------------- events

def snapshot(planner):
    """A copy of the planner's levels (fields copied) for drawing later."""
    snap = copy.copy(planner)
    snap.levels = [dataclasses.replace(lev, field=None if lev.field is None else lev.field.copy())
                   for lev in planner.levels]
    return snap


def coarse_agreement(blocked, robot, goal) -> dict:
    """How often a converged coarse level would steer right: at every cell of the
    initial descent path, the angle between each coarse level's vector and the
    finest level's (all levels solved exactly)."""
    from harmonic_mpi.anytime import AnytimePlanner, angle
    from harmonic_mpi.paths import plan
    ap = AnytimePlanner(blocked, goal, robot, levels=LEVELS, solver="direct")
    ap.step(LEVELS)
    fine = ap.levels[0]
    cells = [c for c in plan(fine.problem, fine.log_v(), robot).path if not fine.problem.goal[c[1], c[0]]]
    out = {"path_cells": len(cells), "levels": []}
    for k, lev in enumerate(ap.levels[1:], start=1):
        ang = []
        for x, y in cells:
            v, ref = lev.vector(x, y), fine.vector(x, y)
            ang.append(angle(v, ref) if v is not None and ref is not None else 180.0)
        ang = np.array(ang)
        out["levels"].append({"level": k, "factor": lev.factor,
                              "share": float((ang <= AGREE_DEGREES).mean()) if len(ang) else None,
                              "median_degrees": float(np.median(ang)) if len(ang) else None,
                              "at_robot_degrees": float(ang[0]) if len(ang) else None})
    return out


def bench_events(maps_dir: Path, quick: bool, figure: dict) -> dict:
    counts = EVENTS_QUICK if quick else EVENTS_FULL
    cap = RBGS_CAP_S[quick]
    windows = [w for w in WINDOWS if w["name"] in QUICK_WINDOWS] if quick else WINDOWS
    out = {"levels": LEVELS, "tol": TOL, "agree_degrees": AGREE_DEGREES,
           "events": {"initial": 1, **counts}, "rbgs_cap_s": cap, "direct_cap_s": DIRECT_CAP_S,
           "targets_s": {"first_correct": CORRECT_TARGET_S, "finest_converged": CONVERGED_TARGET_S},
           "rules": {
               "pair": f"robot and goal: default_rng(3), two cells of the largest 4-connected free "
                       f"component at least {PAIR_DISTANCE:g} cells apart (Euclidean)",
               "obstacle": f"the robot moves {ROBOT_ADVANCE} cells along the descent path of the "
                           f"previous converged field (paths.plan on the single-level direct solve), "
                           f"then a {OBSTACLE_SIDE}x{OBSTACLE_SIDE} block appears centred on that path "
                           "1/3 of the way from the robot (else the nearest fraction that keeps the "
                           "robot connected)",
               "goal": f"the goal moves to a reachable cell >= {GOAL_MOVE_DISTANCE:g} from the old "
                       f"goal and >= {GOAL_ROBOT_DISTANCE:g} from the robot (default_rng(5))",
               "timing": "t = 0 just before AnytimePlanner(...) (initial) or update_map(...); one "
                         "vector() query after it, then step() and vector() alternately until the "
                         "finest level converges or the cap passes; the queries are timed too",
               "reference": "the finest level's vector at the robot once converged (capped: the "
                            "single-level direct solve's); correct = within agree_degrees",
               "summary": "max and median over the changes (obstacle and goal events); the initial "
                          "build is reported beside"},
           "windows": []}
    warm_up_planner()
    for spec in windows:
        blocked, path = load_window(maps_dir, spec)
        entry = {"window": spec["name"], "map": spec["map"], "path": path, "size": spec["size"],
                 "crop": [spec["rows"], spec["cols"]], "targets_apply": spec["size"] == 512}
        if blocked is None:
            entry.update(available=False, reason=f"{path} missing: window skipped")
            log(f"  {spec['name']}: skipped ({path} missing)")
            out["windows"].append(entry)
            continue
        robot, goal, comp = pick_pair(blocked, PAIR_DISTANCE, seed=3)
        states, notes = make_scenario(blocked, robot, goal, counts["obstacle"], counts["goal"])
        entry.update(available=True, component_cells=int(comp.sum()), robot=list(robot),
                     goal=list(goal), notes=notes, results={}, summary={})
        entry["coarse_agreement"] = coarse_agreement(blocked, robot, goal)
        log(f"  {spec['name']:13s} coarse levels within {AGREE_DEGREES:g} deg of the finest along "
            f"the path: " + ", ".join(f"level {a['level']} {a['share']:.2f}"
                                      for a in entry["coarse_agreement"]["levels"]))
        for solver in SOLVERS:
            hook = figure_hook(figure) if solver == "rbgs" and spec["name"] == FIGURE_WINDOW \
                and "planner" not in figure else None
            recs = replay(states, solver, cap if solver == "rbgs" else DIRECT_CAP_S, hook=hook,
                          window=spec["name"])
            entry["results"][solver] = recs
            s = summarise_events(recs)
            entry["summary"][solver] = s
            log(f"  {spec['name']:13s} {solver:6s}: first correct max {fmt(s['first_correct_max_s'])} "
                f"median {fmt(s['first_correct_median_s'])} s, finest converged max "
                f"{fmt(s['finest_converged_max_s'])} median {fmt(s['finest_converged_median_s'])} s"
                + (f" ({s['capped']} capped)" if s["capped"] else ""))
        out["windows"].append(entry)
    return out


def figure_hook(figure: dict):
    """Keep the rbgs planner of the figure window at the first moment its coarse levels
    have converged and its finest has not (else: just after all converged)."""
    def hook(ap, t, ev):
        if "planner" in figure:
            return
        coarse_done = all(lev.converged for lev in ap.levels[1:])
        if (coarse_done and not ap.converged) or ap.converged:
            figure.update(planner=snapshot(ap), robot=tuple(ev["robot"]), t_s=t,
                          event=ev["event"], kind=ev["kind"], window=ev["window"],
                          solver=ev["solver"],
                          moment="coarse levels converged, finest not" if not ap.converged
                          else "just after all levels converged")
    return hook


def figure_from_office(figure: dict) -> None:
    """The figure's planner state from the office map, when its window is missing."""
    blocked, _ = load_blocked(DEFAULT_MAPS, "office")
    robot, goal, _ = pick_pair(blocked, ESTIMATE_PAIR_DISTANCE, seed=3)
    states, _ = make_scenario(blocked, robot, goal, 0, 0)
    replay(states, "rbgs", RBGS_CAP_S[True], hook=figure_hook(figure), window="office")


def event_targets(events: dict) -> dict:
    """The 512 windows, the default (multigrid) level solver: overall pass/fail; the
    others beside."""
    big = [w for w in events["windows"] if w.get("available") and w["size"] == 512]
    out = {"windows": [w["window"] for w in big],
           "missing": [w["window"] for w in events["windows"] if w["size"] == 512 and not w.get("available")],
           "first_correct_limit_s": CORRECT_TARGET_S, "finest_converged_limit_s": CONVERGED_TARGET_S}
    for solver in SOLVERS:
        recs = [r for w in big for r in w["results"][solver]]
        s = summarise_events(recs) if recs else None
        out[solver] = None if s is None else {
            "changes": s["changes"], "capped": s["capped"],
            "first_correct_max_s": s["first_correct_max_s"],
            "first_correct_median_s": s["first_correct_median_s"],
            "finest_converged_max_s": s["finest_converged_max_s"],
            "finest_converged_median_s": s["finest_converged_median_s"],
            "first_correct_pass": s["first_correct_pass"],
            "finest_converged_pass": s["finest_converged_pass"]}
    d = out["multigrid"]
    out["measured"] = bool(big)
    out["pass"] = bool(d and d["first_correct_pass"] and d["finest_converged_pass"] and not out["missing"])
    return out
