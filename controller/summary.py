"""The controller's summary of a run (docs/controller.md, "The summary"): the counts a
run that fell short is read by, kept apart from the loop that makes them."""
from __future__ import annotations

import time
from collections import Counter

import numpy as np

NOTES_KEPT = 8              # distinct no-direction notes the summary counts


class NoteCounter(Counter):
    """Why the planner gave no direction, counted, so that the summary of a run that
    fell short says why its robot stood; at most ``kept`` notes (they name cells),
    the rest under ``(other notes)``."""

    def __init__(self, kept: int = NOTES_KEPT):
        super().__init__()
        self.kept = kept

    def count(self, note) -> None:
        key = str(note or "no note")[:200]
        if key not in self and len(self) >= self.kept:
            key = "(other notes)"
        self[key] += 1


def loop_ms(busy) -> dict:
    """Milliseconds each tick spent working (telemetry, replies, rule, observers)."""
    if not busy:
        return {"mean": None, "p99": None, "max": None}
    b = np.asarray(busy) * 1e3
    return {"mean": round(float(b.mean()), 3), "p99": round(float(np.percentile(b, 99)), 3),
            "max": round(float(b.max()), 3)}


def run_summary(ctl, reached) -> dict:
    """Controller ``ctl``'s summary line."""
    return {"reached": bool(reached), "seconds": round(time.monotonic() - ctl.t0, 3),
            "distance_m": round(ctl.distance, 3), "collisions": ctl.collisions,
            "commands": ctl.stats["commands"], "levels_used": dict(ctl.levels_used),
            "replans": ctl.stats["replans"], "rules": dict(ctl.rules),
            "planner_reconnects": ctl.link.reconnects,
            "planner_errors": {k[len("planner_error_"):]: v for k, v in ctl.stats.items()
                               if k.startswith("planner_error_")},
            "no_direction": dict(ctl.no_direction.most_common()),
            "telemetry": {"accepted": ctl.codec.stats["accepted"],
                          "rejected": sum(v for k, v in ctl.codec.stats.items() if k != "accepted")},
            "deadline_misses": ctl.deadline_misses, "goal": list(ctl.goal),
            "loop_ms": loop_ms(ctl.busy)}
