"""The controller's summary of a run (docs/controller.md, "The summary"): the counts a
run that fell short is read by, kept apart from the loop that makes them."""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field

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


@dataclass
class RunStats:
    """The run's counts, which the loop makes and the summary and the frames read."""
    commands: int = 0                 # commands sent to the robot
    send_errors: int = 0              # ... that the socket refused
    replans: int = 0                  # obstacle changes sent to the planner
    collisions: int = 0               # the robot's own count (telemetry)
    deadline_misses: int = 0          # ticks that started late (controller/main.py, run)
    distance: float = 0.0             # metres driven, from the telemetry's poses
    planner_errors: Counter = field(default_factory=Counter)   # the planner's refusals, by reason
    levels_used: Counter = field(default_factory=Counter)      # the level that steered, by level
    rules: Counter = field(default_factory=Counter)            # the TR rules fired
    no_direction: NoteCounter = field(default_factory=NoteCounter)


def run_summary(ctl, reached) -> dict:
    """Controller ``ctl``'s summary line."""
    st = ctl.run_stats
    return {"reached": bool(reached), "seconds": round(time.monotonic() - ctl.t0, 3),
            "distance_m": round(st.distance, 3), "collisions": st.collisions,
            "commands": st.commands, "levels_used": dict(st.levels_used),
            "replans": st.replans, "rules": dict(st.rules),
            "planner_reconnects": ctl.link.reconnects,
            "planner_errors": dict(st.planner_errors),
            "no_direction": dict(st.no_direction.most_common()),
            "telemetry": {"accepted": ctl.codec.stats["accepted"],
                          "rejected": sum(v for k, v in ctl.codec.stats.items() if k != "accepted")},
            "deadline_misses": st.deadline_misses, "goal": list(ctl.goal),
            "loop_ms": ctl.busy.summary_ms()}
