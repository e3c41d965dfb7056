"""Plane geometry shared by the planner's clients: the controller and the simulated robot."""
from __future__ import annotations

import math


def wrap_angle(a: float) -> float:
    """``a`` radians as the equal angle in [-pi, pi]; exact (IEEE remainder by 2 pi), so
    an angle already in range comes back unchanged."""
    return math.remainder(a, math.tau)
