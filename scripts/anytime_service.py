"""bench_anytime's ``service`` section: the events of the 512 x 512 windows replayed
against the planner service over its socket (``scripts/service_replay.py``), in one
process and under ``mpiexec -n P harmonic-planner``, against the same targets."""
from __future__ import annotations

from pathlib import Path

from anytime_common import (EVENTS_FULL, EVENTS_QUICK, PAIR_DISTANCE, QUICK_WINDOWS, WINDOWS, fmt,
                            load_window)
from benchlib import log
from harmonic_mpi.scenarios import CONVERGED_TARGET_S, CORRECT_TARGET_S, make_scenario, pick_pair


def bench_service(maps_dir: Path, quick: bool, ranks: int) -> dict:
    """bench_events' states on the 512 windows, against harmonic-planner in one process
    and under mpiexec -n ``ranks``."""
    from service_replay import replay_service
    counts = EVENTS_QUICK if quick else EVENTS_FULL
    out = {"ranks": [1] + ([ranks] if ranks > 1 else []), "events": {"initial": 1, **counts},
           "targets_s": {"first_correct": CORRECT_TARGET_S, "finest_converged": CONVERGED_TARGET_S},
           "windows": []}
    for spec in WINDOWS:
        if spec["size"] != 512 or (quick and spec["name"] not in QUICK_WINDOWS):
            continue
        blocked, path = load_window(maps_dir, spec)
        if blocked is None:
            out["windows"].append({"window": spec["name"], "available": False,
                                   "reason": f"{path} missing: window skipped"})
            continue
        robot, goal, _ = pick_pair(blocked, PAIR_DISTANCE, seed=3)
        states, notes = make_scenario(blocked, robot, goal, counts["obstacle"], counts["goal"])
        entry = {"window": spec["name"], "available": True, "notes": notes, "runs": {}}
        for p in out["ranks"]:
            run = replay_service(states, p)
            entry["runs"][str(p)] = run
            s = run.get("summary")
            log(f"  {spec['name']:13s} ranks {p}: " + (run["error"] if s is None else
                f"first correct max {fmt(s['first_correct']['max_s'])} s (cold goal "
                f"{fmt(s['cold_goal_first_correct']['max_s'])} s), finest converged max "
                f"{fmt(s['finest_converged']['max_s'])} s"))
        out["windows"].append(entry)
    out["targets"] = {}
    for p in out["ranks"]:
        runs = [w["runs"][str(p)] for w in out["windows"] if w.get("available")]
        evs = [e for r in runs for e in r.get("events", [])]
        if not evs or any("error" in r for r in runs):
            out["targets"][str(p)] = {"measured": False}
            continue
        from service_replay import summarise
        s = summarise(evs)
        fc, fv, cg = (s[k]["max_s"] for k in ("first_correct", "finest_converged", "cold_goal_first_correct"))
        out["targets"][str(p)] = {
            "measured": True, "first_correct_max_s": fc, "finest_converged_max_s": fv,
            "cold_goal_first_correct_max_s": cg,
            "first_correct_pass": fc is not None and fc <= CORRECT_TARGET_S,
            "finest_converged_pass": fv is not None and fv <= CONVERGED_TARGET_S,
            "cold_goal_first_correct_pass": cg is not None and cg <= CORRECT_TARGET_S}
    return out


def print_service(sv: dict) -> None:
    for p, t in sv["targets"].items():
        if not t.get("measured"):
            print(f"service, ranks {p}: not measured")
            continue
        ok = lambda b: "PASS" if b else "MISS"    # noqa: E731
        print(f"service, ranks {p}: first correct max {fmt(t['first_correct_max_s'], '.4f')} s "
              f"({ok(t['first_correct_pass'])}), cold goal {fmt(t['cold_goal_first_correct_max_s'], '.4f')} s "
              f"({ok(t['cold_goal_first_correct_pass'])}), finest converged max "
              f"{fmt(t['finest_converged_max_s'], '.3f')} s ({ok(t['finest_converged_pass'])})")
