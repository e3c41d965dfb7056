"""The controller's logic in-process: teleo-reactive rule selection, rule files, the
durative actions, and the sonar map database."""
import json
import math

import numpy as np
import pytest

from controller import tr
from controller.behaviours import ACTIONS, DEFAULT_PROGRAM, STATE_NAMES, follow_vector
from controller.mapdb import MapDB
from harmonic_mpi.errors import UserError


def state(**kw):
    s = {"at_goal": False, "bumper": False, "front_range": 5.0, "left_range": 5.0,
         "right_range": 5.0, "planner_ok": True, "command_age": 0.1, "has_command": True,
         "heading_error": 0.0, "goal_distance": 10.0}
    s.update(kw)
    return s


@pytest.fixture
def program():
    return tr.build(DEFAULT_PROGRAM, ACTIONS, STATE_NAMES)


def test_first_true_rule_runs_and_keeps_running_while_it_holds(program):
    assert program.select(state()).do == "follow_vector"
    assert program.select(state(front_range=0.2)).name == "collision-imminent"
    assert program.select(state(front_range=0.2, bumper=True)).name == "bumped"   # higher wins
    assert program.select(state(front_range=0.2, bumper=True, at_goal=True)).do == "stop"
    assert program.select(state(planner_ok=False)).name == "planner-lost"
    assert program.select(state(command_age=2.0)).name == "planner-lost"
    # the durative action: the same rule tick after tick is one episode
    for _ in range(5):
        program.select(state())
    names = [n for _, n in program.switches]
    assert names == ["follow", "collision-imminent", "bumped", "goal-reached", "planner-lost", "follow"]


def test_safety_overrides_the_planner(program):
    """Whatever the planner says (a fresh command straight ahead), an imminent
    collision turns the robot on the spot and a bump backs it off."""
    v, w = ACTIONS[program.select(state(front_range=0.2, left_range=2.0, right_range=0.5)).do](
        state(front_range=0.2, left_range=2.0, right_range=0.5))
    assert v == 0.0 and w > 0                                     # towards the open left
    s = state(bumper=True, left_range=0.3, right_range=1.0)
    v, w = ACTIONS[program.select(s).do](s)
    assert v < 0 and w < 0


@pytest.mark.parametrize("err", [-2.4, -1.2, 1.2, 2.4])
def test_blocked_ahead_it_turns_towards_a_trajectory_off_the_front(program, err):
    """The trajectory off to one side and the front blocked (a wall 0.23 m ahead beside
    a door): the turn goes towards the trajectory, the way follow_vector turns too,
    even where the other side is more open.  Turning away instead, the two rules
    swung the robot back and forth for a minute (a clean-clone run's livelock)."""
    open_side = -1 if err > 0 else 1                  # the more open side: the other way
    s = state(front_range=0.2, heading_error=err, left_range=2.0 if open_side > 0 else 0.5,
              right_range=0.5 if open_side > 0 else 2.0)
    rule = program.select(s)
    v, w = ACTIONS[rule.do](s)
    assert rule.name == "collision-imminent" and v == 0.0
    assert math.copysign(1, w) == math.copysign(1, err) == math.copysign(1, follow_vector(s)[1])


def test_follow_vector_turns_towards_the_direction_and_slows():
    v0, w0 = follow_vector(state(heading_error=0.0))
    v1, w1 = follow_vector(state(heading_error=1.0))
    v2, _ = follow_vector(state(heading_error=math.pi))
    assert v0 > v1 > 0 and w1 > 0 and w0 == 0 and v2 == 0
    assert follow_vector(state(front_range=0.3))[0] < v0 * 0.5   # close ahead: slow
    assert follow_vector(state(goal_distance=0.05))[0] <= 0.1


def test_rule_files_and_their_errors(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("program: mine\nrules:\n  - {name: a, when: 'bumper', do: stop}\n"
                 "  - {name: b, when: 'true', do: follow_vector}\n")
    p = tr.load(f, ACTIONS, STATE_NAMES)
    assert p.name == "mine" and [r.name for r in p.rules] == ["a", "b"]
    j = tmp_path / "p.json"
    j.write_text(json.dumps(DEFAULT_PROGRAM))
    assert len(tr.load(j, ACTIONS, STATE_NAMES).rules) == 5
    bad = [
        ("rules: []", "non-empty"),
        ("rules:\n  - {when: 'true'}", "needs 'when' and 'do'"),
        ("rules:\n  - {when: 'speed > 1', do: stop}\n  - {when: 'true', do: stop}", "unknown state value"),
        ("rules:\n  - {when: 'true', do: fly}", "unknown action"),
        ("rules:\n  - {when: 'bumper', do: stop}", "last rule"),
        ("rules:\n  - {when: '__import__(\"os\")', do: stop}\n  - {when: 'true', do: stop}", "not allowed"),
        ("rules:\n  - {when: 'bumper.x', do: stop}\n  - {when: 'true', do: stop}", "not allowed"),
        ("rules:\n  - {when: 'a >', do: stop}", "not an expression"),
        ("rules: [", "not a valid TR program"),
    ]
    for text, fragment in bad:
        f.write_text(text)
        with pytest.raises(UserError, match=fragment):
            tr.load(f, ACTIONS, STATE_NAMES)
    with pytest.raises(UserError, match="cannot read"):
        tr.load(tmp_path / "missing.yaml", ACTIONS, STATE_NAMES)


def test_conditions_evaluate_like_python_on_numbers():
    c = tr.Condition("front_range < 0.3 and not bumper or command_age / 2 >= 1")
    assert c.names == {"front_range", "bumper", "command_age"}
    for fr, b, age in [(0.2, False, 0.0), (0.2, True, 0.0), (0.5, False, 3.0), (0.5, False, 1.0)]:
        want = (fr < 0.3 and not b) or age / 2 >= 1
        assert c({"front_range": fr, "bumper": b, "command_age": age}) == want
    assert tr.Condition("1 < front_range < 2")({"front_range": 1.5})
    assert not tr.Condition("1 < front_range < 2")({"front_range": 2.5})


def test_mapdb_discovers_an_obstacle_missing_from_the_prior_map():
    prior = np.zeros((60, 60), dtype=bool)
    prior[0, :] = prior[-1, :] = prior[:, 0] = prior[:, -1] = True
    db = MapDB(prior, resolution=0.1)
    truth_x = 4.0                                   # a box the prior map lacks, 1.5 m ahead
    pose = (2.0, 3.0, 0.0)                          # facing +x (east)
    added_all = []
    for _ in range(4):                              # a few rings of the same echo
        added, cleared = db.integrate(pose, [truth_x - pose[0] - 0.23], [0.0])
        added_all += added
        assert not cleared
    assert added_all, "the echo never became an obstacle"
    xs = {x for x, _ in added_all}
    assert all(abs((x + 0.5) * 0.1 - truth_x) <= 0.15 for x in xs)
    assert db.blocked[db.cell(truth_x, 3.0)[1], db.cell(truth_x, 3.0)[0]]
    # the obstacle goes away: readings at max range clear it again, once
    cleared_all = []
    for _ in range(12):
        _, cleared = db.integrate(pose, [6.5], [0.0])
        cleared_all += cleared
    assert set(cleared_all) == set(added_all)
    # an echo learnt, then readings that only clear (the ones the map explains, which
    # echo off a wall beyond it) take it back, and clear readings never add a cell
    for _ in range(10):                 # (the clearing above left it well below zero)
        db.integrate(pose, [truth_x - pose[0] - 0.23], [0.0])
    assert db.blocked[db.cell(truth_x, 3.0)[1], db.cell(truth_x, 3.0)[0]]
    cleared_all, added_all = [], []
    for _ in range(12):
        added, cleared = db.integrate(pose, [math.nan], [0.0], clear=[5.0 - pose[0] - 0.23])
        cleared_all += cleared
        added_all += added
    assert cleared_all and not added_all
    assert not db.blocked[db.cell(truth_x, 3.0)[1], db.cell(truth_x, 3.0)[0]]
    # prior obstacles are never cleared, whatever the sonar says
    for _ in range(20):
        db.integrate((0.5, 3.0, math.pi), [6.5], [0.0])
    assert db.blocked[:, 0].all()
