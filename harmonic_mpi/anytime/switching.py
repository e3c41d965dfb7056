"""Which level steers: the paper's switching rules."""
from __future__ import annotations

import math

RULES = ("residual", "agreement")


def angle(a, b) -> float:
    """Degrees between two unit vectors."""
    return math.degrees(math.acos(max(-1.0, min(1.0, a[0] * b[0] + a[1] * b[1]))))


def switch_level(rule: str, converged, vecs, control: int, agree: float = 10.0) -> int:
    """The paper's switching rules: the level that steers next, given the one that
    steers now (``control``; control only climbs towards level 0) and each level's
    converged flag and unit vector at the robot (None: no direction).
    ``residual``: the finest converged level with a direction.  ``agreement``:
    climb while the next finer level's vector is within ``agree`` degrees."""
    if rule == "residual":
        return next((k for k in range(control) if converged[k] and vecs[k] is not None), control)
    k = control
    while k > 0 and vecs[k] is not None and vecs[k - 1] is not None \
            and angle(vecs[k], vecs[k - 1]) <= agree:
        k -= 1
    return k
