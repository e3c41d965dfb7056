"""The controller's durative actions and the built-in TR program.

An action maps the state the controller sees this tick to a velocity command
(v m/s, w rad/s) for the synchro-drive robot.  The state values are those named
in ``STATE_NAMES``; a TR program's conditions may read any of them.
"""
from __future__ import annotations

import math

V_MAX = 0.5            # m/s, below the robot's 0.6 so the safety rules have room
W_MAX = 1.0            # rad/s
TURN_GAIN = 2.0        # rad/s per rad of heading error
SAFE_RANGE = 0.45      # m of sonar range ahead below which the robot slows to a stop
FRONT_ARC = math.radians(30.0)   # a trajectory direction within this of the heading points at the front

STATE_NAMES = {
    "at_goal": "the robot is within the goal tolerance",
    "bumper": "the bumper reports contact",
    "front_range": "least sonar range over the front three sonars (m)",
    "left_range": "least range over the left sonars (m)",
    "right_range": "least range over the right sonars (m)",
    "planner_ok": "the planner answered recently",
    "command_age": "seconds since the last trajectory command arrived",
    "has_command": "a trajectory command with a direction is held",
    "heading_error": "the trajectory direction less the robot's heading (rad, in -pi..pi)",
    "goal_distance": "metres to the goal",
}

# The built-in program: the rules, most urgent first.
DEFAULT_PROGRAM = {
    "program": "spott-default",
    "rules": [
        {"name": "goal-reached", "when": "at_goal", "do": "stop"},
        {"name": "bumped", "when": "bumper", "do": "back_off"},
        {"name": "collision-imminent", "when": "front_range < 0.3", "do": "turn_away"},
        {"name": "planner-lost", "when": "not planner_ok or command_age > 1.0 or not has_command",
         "do": "stop"},
        {"name": "follow", "when": "true", "do": "follow_vector"},
    ],
}


def stop(s):
    return 0.0, 0.0


def back_off(s):
    """Reverse slowly, turning away from the nearer side."""
    return -0.1, (0.5 if s["left_range"] > s["right_range"] else -0.5)


def turn_away(s):
    """Turn on the spot: towards the trajectory direction where it lies off the
    blocked front, else towards the more open side.  A turn in place cannot collide
    (the body is round), and turning the other way fought ``follow_vector``: beside a
    door, with the wall 0.23 m ahead whenever it faced the door, the robot swung
    between the two rules for a minute and never went through."""
    err = s["heading_error"]
    if s["has_command"] and abs(err) > FRONT_ARC:
        return 0.0, (W_MAX if err > 0 else -W_MAX)
    return 0.0, (W_MAX if s["left_range"] > s["right_range"] else -W_MAX)


def follow_vector(s):
    """Steer onto the trajectory direction; slow down while turning and near obstacles."""
    err = s["heading_error"]
    w = max(-W_MAX, min(W_MAX, TURN_GAIN * err))
    v = V_MAX * max(0.0, math.cos(err)) ** 2
    v *= max(0.0, min(1.0, (s["front_range"] - 0.25) / (SAFE_RANGE - 0.25 + 1e-9)))
    v = min(v, max(0.1, s["goal_distance"]))          # no overshoot of the goal
    return v, w


ACTIONS = {"stop": stop, "back_off": back_off, "turn_away": turn_away,
           "follow_vector": follow_vector}
