"""The planner service in process: the world-frame answers of ``Service.handle`` on a
small map (commands, a robot on a blocked cell, status and its counts, goals,
intermediate goals and obstacles, refused requests, frames and envelopes, the field
and its levels), and that a warmed-up service loads nothing on the request path."""
import math

import msgpack
import numpy as np
import pytest

from harmonic_mpi.maps import OccupancyGrid
from harmonic_mpi.service import protocol as P
from harmonic_mpi.service.engine import FieldEngine
from harmonic_mpi.service.server import Service
from conftest import KERNELS_LOADED
from test_service_protocol import msg

RES = 0.5                                       # metres per cell of the test map


# -- the service in process ---------------------------------------------------------

def room(h=20, w=24):
    """A walled room with a wall from the top down to row 12 at column 12."""
    b = np.zeros((h, w), dtype=bool)
    b[0, :] = b[-1, :] = b[:, 0] = b[:, -1] = True
    b[:13, 12] = True
    return OccupancyGrid(b, resolution=RES, origin=(-1.0, 2.0))


def centre(grid, x, y):
    """World metres of cell (x, y)'s centre."""
    wx, wy = grid.cell_to_world(x, y)
    return {"x": wx, "y": wy}


@pytest.fixture
def service():
    grid = room()
    return Service(grid, FieldEngine(grid.blocked, levels=2), max_frame=P.MAX_FRAME)


def ask(svc, kind, envelope=(b"client",), **fields):
    frames = svc.handle(list(envelope) + [msg(kind, **fields)])
    assert frames[:-1] == list(envelope)
    return msgpack.unpackb(frames[-1], raw=False)


def converge(svc, limit=200_000):
    for _ in range(limit):
        if not svc.engine.iterating:
            return
        svc.tick()
    raise AssertionError("no convergence")


def test_direction_is_in_the_world_frame(service):
    grid = service.state.grid
    # robot low in the room (world y small), goal straight above it: up is +y
    ask(service, "set_robot", theta=0.0, **centre(grid, 5, 16))
    r = ask(service, "set_goal", **centre(grid, 5, 3))
    assert r["type"] == "set_goal_ok" and r["changed"] and r["map_version"] == 1
    converge(service)
    cmd = ask(service, "get_command")
    assert cmd["converged"] and cmd["level"] == 0 and not cmd["at_goal"]
    dx, dy = cmd["direction"]
    assert math.isclose(math.hypot(dx, dy), 1.0) and dy > 0.99
    # past the wall on the right: the route runs under its end (row 13, down in the grid)
    ask(service, "set_robot", theta=0.0, **centre(grid, 8, 5))
    ask(service, "set_goal", **centre(grid, 16, 5))
    converge(service)
    dx, dy = ask(service, "get_command")["direction"]
    assert dy < -0.5                          # down the map is -y in the world


def test_a_robot_on_a_blocked_cell_is_led_to_the_nearest_free_cell(service):
    """A robot whose centre lies in an obstacle (its padding: sonar found the obstacle
    as it passed) has no field direction there; it is led out, or it would stand
    forever."""
    grid = service.state.grid
    ask(service, "set_robot", theta=0.0, **centre(grid, 12, 5))     # on the a-priori wall
    ask(service, "set_goal", **centre(grid, 16, 5))
    converge(service)
    cmd = ask(service, "get_command")
    # (11, 5) and (13, 5) are as near: the one on the goal's side
    assert cmd["converged"] and cmd["escape"] == [13, 5] and cmd["level"] is None
    assert cmd["direction"] == pytest.approx([1.0, 0.0]) and not cmd["focus"]
    assert cmd["note"] == "the robot's cell (12, 5) is blocked: leading it out to the free cell (13, 5)"
    ask(service, "set_robot", theta=0.0, **centre(grid, 5, 16))     # free: the field's direction
    cmd = ask(service, "get_command")
    assert cmd["direction"] is not None and cmd["level"] is not None and "escape" not in cmd
    # an obstacle found under the robot, off its centre: out the nearer way, from the
    # robot's exact position (a quarter cell right of the centre, so the right)
    wx, wy = grid.cell_to_world(5, 16)
    ask(service, "add_obstacles", cells=[[wx, wy]])
    ask(service, "set_robot", theta=0.0, x=wx + RES / 4, y=wy)
    for _ in range(3):
        service.tick()
    cmd = ask(service, "get_command")
    assert cmd["escape"] == [6, 16] and cmd["direction"][0] > 0.9


def test_a_blocked_robot_is_led_out_in_a_window_too():
    grid = room()
    svc = Service(grid, FieldEngine(grid.blocked, window=12, levels=2), max_frame=P.MAX_FRAME)
    ask(svc, "set_robot", theta=0.0, **centre(grid, 12, 8))         # on the wall, low down
    ask(svc, "set_goal", **centre(grid, 20, 5))                       # outside the window
    converge(svc)
    assert ask(svc, "status")["window"] != [0, 0]
    cmd = ask(svc, "get_command")
    assert cmd["escape"] == [13, 8] and cmd["direction"] == pytest.approx([1.0, 0.0])
    # found under a robot that was free: the route starts beside it, so the field stays
    ask(svc, "set_robot", theta=0.0, **centre(grid, 14, 8))
    converge(svc)
    assert ask(svc, "get_command")["level"] is not None
    r = ask(svc, "add_obstacles", cells=[[*grid.cell_to_world(14, 8)]])
    assert r["changed"] and r["note"] is None
    converge(svc)
    cmd = ask(svc, "get_command")
    assert cmd["escape"] in ([15, 8], [14, 7], [14, 9]) and cmd["direction"] is not None


def test_a_robot_deep_inside_an_obstacle_stands():
    b = room().blocked.copy()
    b[12:19, 2:9] = True                     # a 7 x 7 block: no free cell within 2 of its centre
    grid = OccupancyGrid(b, resolution=RES, origin=(-1.0, 2.0))
    svc = Service(grid, FieldEngine(grid.blocked, levels=2), max_frame=P.MAX_FRAME)
    ask(svc, "set_robot", theta=0.0, **centre(grid, 5, 15))
    ask(svc, "set_goal", **centre(grid, 16, 5))
    converge(svc)
    cmd = ask(svc, "get_command")
    assert cmd["direction"] is None and "escape" not in cmd
    assert cmd["note"] == "the robot's cell (5, 15) is blocked"


def test_the_worked_example_of_coordinates(service):
    """docs/protocol.md: on this map (origin (-1, 2) m, 0.5 m cells, 20 rows) the point
    (1.3, 9.1) m lies in cell [4, 5]: column floor((1.3 + 1) / 0.5), row counted from
    the top 19 - floor((9.1 - 2) / 0.5)."""
    assert ask(service, "set_robot", x=1.3, y=9.1, theta=0.0)["cell"] == [4, 5]
    assert service.state.grid.cell_to_world(4, 5) == (1.25, 9.25)        # the cell's centre


def test_status_has_the_map_before_any_field_and_window_nil_without_one(service):
    st = ask(service, "status")
    assert st["levels"] == [] and ask(service, "get_field")["reason"] == "no_field"
    assert st["map"] == {"shape": [20, 24], "resolution": RES, "origin": [-1.0, 2.0]}
    ask(service, "set_robot", theta=0.0, **centre(service.state.grid, 3, 16))
    ask(service, "set_goal", **centre(service.state.grid, 20, 16))
    st = ask(service, "status")
    assert len(st["levels"]) == 2 and st["window"] is None and st["endpoint"] is None
    grid = room()
    windowed = Service(grid, FieldEngine(grid.blocked, window=8, levels=2))
    ask(windowed, "set_robot", theta=0.0, **centre(grid, 3, 16))
    ask(windowed, "set_goal", **centre(grid, 5, 14))
    assert ask(windowed, "status")["window"] == [0, 12]        # 8 x 8 around (3, 16), clamped


def test_requests_counts_what_was_served_and_errors_every_refusal(service):
    grid = service.state.grid
    refusals = [("set_goal", {"x": "1", "y": 2}, "wrong_type"),
                ("set_goal", {"x": 1.0}, "missing_field"),
                ("status", {"loud": 1}, "unknown_field"),
                ("set_goal", {"x": float("nan"), "y": 2}, "non_finite"),
                ("set_intermediate", {"name": "", "x": 1, "y": 2}, "bad_value"),
                ("set_goal", {"x": -50.0, "y": 3.0}, "outside_map"),
                ("set_goal", centre(grid, 12, 3), "blocked_cell"),
                ("get_field", {}, "no_field")]
    for kind, fields, reason in refusals:
        assert ask(service, kind, **fields)["reason"] == reason
    st = ask(service, "status")
    assert st["requests"] == {"status": 1}                    # a status reply counts itself
    assert st["errors"] == {reason: 1 for _, _, reason in refusals}
    ask(service, "set_goal", **centre(grid, 20, 16))
    assert ask(service, "status")["requests"] == {"status": 2, "set_goal": 1}


def test_a_field_that_fits_no_frame_is_field_too_large():
    grid = room()
    svc = Service(grid, FieldEngine(grid.blocked, levels=1), max_frame=P.FIELD_OVERHEAD + 4)
    ask(svc, "set_robot", theta=0.0, **centre(grid, 3, 16))
    ask(svc, "set_goal", **centre(grid, 20, 16))
    r = ask(svc, "get_field", id=11)
    assert (r["type"], r["reason"], r["id"]) == ("error", "field_too_large", 11)
    assert "24x20" in r["error"] and svc.errors == {"field_too_large": 1}
    # what status counts (its reply, with start-up marks, is itself over so small a frame)
    assert "get_field" not in svc.requests


WARM_PROBE = KERNELS_LOADED + """
sys.path.insert(0, "tests")
from test_service_handle import Service, FieldEngine, ask, centre, room
def loaded():
    return {m for m in sys.modules if not m.startswith(("numba", "llvmlite"))}, kernels_loaded()
grid = room(40, 48)
svc = Service(grid, FieldEngine(grid.blocked, window=WINDOW, levels=3, solver=SOLVER))
svc.engine.warm_up()
before = loaded()
ask(svc, "set_robot", theta=0.0, **centre(grid, 3, 30))
ask(svc, "set_goal", **centre(grid, 44, 30))
for _ in range(20000):
    if not svc.engine.iterating:
        break
    svc.tick()
    ask(svc, "get_command")
ask(svc, "get_field")
after = loaded()
print(sorted(after[0] - before[0]), {k: v for k, v in after[1].items() if before[1].get(k) != v})
"""


@pytest.mark.parametrize("window, solver", [(None, "rbgs"), (16, "rbgs"), (None, "direct")])
def test_warm_up_leaves_nothing_to_load_on_the_request_path(window, solver):
    """After ``warm_up`` a first goal, its field's convergence and the field itself
    import no module and compile or load no numba kernel (the first set_goal of a
    fresh service blocked the socket for 290-340 ms on that)."""
    import subprocess
    import sys
    from conftest import ROOT
    code = WARM_PROBE.replace("WINDOW", repr(window)).replace("SOLVER", repr(solver))
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[] {}"


def test_intermediate_goals_come_first_in_the_order_set(service):
    grid = service.state.grid
    ask(service, "set_robot", theta=0.0, **centre(grid, 3, 3))
    ask(service, "set_goal", **centre(grid, 20, 16))
    assert service.engine.goal == (20, 16)
    ask(service, "set_intermediate", name="a", **centre(grid, 5, 16))
    ask(service, "set_intermediate", name="b", **centre(grid, 16, 16))
    assert service.engine.goal == (5, 16)
    ask(service, "set_intermediate", name="a", **centre(grid, 6, 16))      # moved, keeps its place
    assert service.engine.goal == (6, 16)
    cmd = ask(service, "get_command")
    assert cmd["goal"]["name"] == "a"
    ask(service, "unset_intermediate", name="a")
    assert service.engine.goal == (16, 16)
    r = ask(service, "unset_intermediate", name="never-set")               # retry-safe
    assert r["type"] == "unset_intermediate_ok" and not r["changed"]
    ask(service, "unset_intermediate", name="b")
    assert service.engine.goal == (20, 16)
    for k in range(64):
        assert ask(service, "set_intermediate", name=f"w{k}", **centre(grid, 3, 5))["changed"]
    r = ask(service, "set_intermediate", name="one-too-many", **centre(grid, 3, 5))
    assert r["reason"] == "bad_value" and len(service.state.intermediates) == 64
    for k in range(64):
        ask(service, "unset_intermediate", name=f"w{k}")
    ask(service, "set_robot", theta=0.0, **centre(grid, 20, 16))
    converge(service)
    cmd = ask(service, "get_command")
    assert cmd["at_goal"] and cmd["direction"] is None and cmd["note"] == "at the goal"
    ask(service, "unset_goal")
    cmd = ask(service, "get_command")
    assert cmd["direction"] is None and cmd["goal"] is None and "no goal" in cmd["note"]


def test_obstacles_clear_only_what_was_added(service):
    grid = service.state.grid
    ask(service, "set_robot", theta=0.0, **centre(grid, 3, 16))
    ask(service, "set_goal", **centre(grid, 20, 16))
    # a rectangle in metres: rows grow down while y grows up
    x0, y0 = grid.cell_to_world(15, 8)
    x1, y1 = grid.cell_to_world(17, 6)
    r = ask(service, "add_obstacles", rects=[[x0, y0, x1, y1]], cells=[[*grid.cell_to_world(2, 2)]])
    assert r["changed"] and r["map_version"] == 2 and not r["converged"]
    expect = np.zeros_like(grid.blocked)
    expect[6:9, 15:18] = expect[2, 2] = True
    assert (service.state.added == expect).all()
    assert ask(service, "add_obstacles", cells=[[*grid.cell_to_world(2, 2)]])["changed"] is False
    # removing over the a-priori wall and the room clears only the added cells
    (ox, oy), far = grid.origin, (grid.width * RES - 1e-6, grid.height * RES - 1e-6)
    r = ask(service, "remove_obstacles", rects=[[ox, oy, ox + far[0], oy + far[1]]])
    assert r["changed"] and r["map_version"] == 3
    assert not service.state.added.any()
    assert (service.state.blocked() == grid.blocked).all()
    r = ask(service, "remove_obstacles", cells=[[*grid.cell_to_world(12, 3)]])     # the wall
    assert not r["changed"] and service.state.blocked()[3, 12]


def test_a_goal_made_blocked_leaves_no_field_until_cleared(service):
    grid = service.state.grid
    ask(service, "set_robot", theta=0.0, **centre(grid, 3, 16))
    ask(service, "set_goal", **centre(grid, 20, 16))
    r = ask(service, "add_obstacles", cells=[[*grid.cell_to_world(20, 16)]])
    assert r["type"] == "add_obstacles_ok" and "blocked" in r["note"]
    cmd = ask(service, "get_command")
    assert cmd["direction"] is None and "blocked" in cmd["note"]
    assert ask(service, "get_field")["reason"] == "no_field"
    ask(service, "remove_obstacles", cells=[[*grid.cell_to_world(20, 16)]])
    converge(service)
    assert ask(service, "get_command")["direction"] is not None


def test_a_far_goal_without_a_route_is_a_note_not_an_error():
    from harmonic_mpi.maps import load_map
    from conftest import OFFICE
    grid = load_map(OFFICE)
    svc = Service(grid, FieldEngine(grid.blocked, window=32, levels=2))
    ask(svc, "set_robot", theta=0.0, **centre(grid, 5, 31))
    # a ring of obstacles around the robot, sent before any goal: the pocket inside
    # is in no room of the graph
    ring = [(x, y) for x in range(2, 9) for y in (28, 34)] + \
           [(x, y) for y in range(29, 34) for x in (2, 8)]
    ask(svc, "add_obstacles", cells=[[*grid.cell_to_world(x, y)] for x, y in ring])
    r = ask(svc, "set_goal", **centre(grid, 88, 58))                 # far outside the window
    assert r["type"] == "set_goal_ok" and "no room" in r["note"]
    cmd = ask(svc, "get_command")
    assert cmd["direction"] is None and cmd["level"] is None and cmd["age"] is None
    ask(svc, "set_robot", theta=0.0, **centre(grid, 12, 31))         # out in the hallway
    cmd = ask(svc, "get_command")
    assert cmd["direction"] is not None and "note" not in cmd and svc.errors == {}


def test_request_errors_keep_the_state(service):
    grid = service.state.grid
    ask(service, "set_robot", theta=0.0, **centre(grid, 3, 16))
    ask(service, "set_goal", **centre(grid, 20, 16))
    before = (service.state.version, service.engine.goal, service.state.added.copy())
    bad = [("set_goal", {**centre(grid, 12, 3)}, "blocked_cell"),               # the wall
           ("set_goal", {"x": -1.01, "y": 3.0}, "outside_map"),
           ("set_goal", {"x": -1.0 + 24 * RES, "y": 3.0}, "outside_map"),       # the far edge
           ("set_robot", {"x": 1e308, "y": 3.0, "theta": 0.0}, "outside_map"),
           ("add_obstacles", {"cells": [[0.0, 3.0], [99.0, 3.0]]}, "outside_map"),
           ("set_intermediate", {"name": "w", **centre(grid, 0, 0)}, "blocked_cell")]
    for kind, fields, reason in bad:
        r = ask(service, kind, id=5, **fields)
        assert (r["type"], r["reason"], r["id"]) == ("error", reason, 5), (kind, r)
    assert service.state.version == before[0] and service.engine.goal == before[1]
    assert (service.state.added == before[2]).all()          # the first cell was not added
    status = ask(service, "status")
    assert status["errors"] == {"blocked_cell": 2, "outside_map": 4}


def test_frames_and_envelopes(service):
    # REQ-style [identity, empty, payload] gets the same envelope back
    r = ask(service, "status", envelope=(b"id", b""))
    assert r["type"] == "status_ok"
    for frames in ([b"id"], [b"id", b"x", msg("status")], [b"id", b"", b"", msg("status")]):
        out = service.handle(frames)
        assert out[0] == b"id" and len(out) == 2
        r = msgpack.unpackb(out[1])
        assert r["type"] == "error" and r["reason"] == "bad_frame" and r["id"] is None
    assert service.errors["bad_frame"] == 3


def test_get_field_fits_the_frame_by_downsampling():
    grid = OccupancyGrid(np.zeros((64, 80), dtype=bool), resolution=0.1)
    full = Service(grid, FieldEngine(grid.blocked, levels=1), max_frame=P.MAX_FRAME)
    small = Service(grid, FieldEngine(grid.blocked, levels=1), max_frame=2048)
    for svc in (full, small):
        assert ask(svc, "get_field")["reason"] == "no_field"
        ask(svc, "set_robot", theta=0.0, **centre(grid, 3, 3))
        ask(svc, "set_goal", **centre(grid, 70, 60))
        for _ in range(20):
            svc.tick()
    f = ask(full, "get_field")
    assert (f["shape"], f["origin"], f["factor"], f["resolution"]) == ([64, 80], [0, 0], 1, 0.1)
    log_v, blocked = P.unpack_field(f)
    assert not blocked.any() and log_v[60, 70] == 0.0 and np.isfinite(log_v).all()
    frames = small.handle([b"c", msg("get_field")])
    g = msgpack.unpackb(frames[-1])
    assert len(frames[-1]) <= 2048 and g["factor"] > 1
    h, w = g["shape"]
    assert (h, w) == (-(-64 // g["factor"]), -(-80 // g["factor"]))
    assert math.isclose(g["resolution"], 0.1 * g["factor"])
    coarse, _ = P.unpack_field(g)
    f0 = g["factor"]
    assert coarse[60 // f0, 70 // f0] == 0.0                  # the block holding the goal
    assert P.field_factor((10, 10), 100) == 0                 # nothing fits: field_too_large


def test_get_field_sends_any_level_of_the_pyramid():
    grid = OccupancyGrid(np.zeros((64, 80), dtype=bool), resolution=0.1)
    svc = Service(grid, FieldEngine(grid.blocked, levels=3), max_frame=P.MAX_FRAME)
    ask(svc, "set_robot", theta=0.0, **centre(grid, 3, 3))
    ask(svc, "set_goal", **centre(grid, 70, 60))
    for _ in range(20):
        svc.tick()
    levels = ask(svc, "status")["levels"]
    fine, top = ask(svc, "get_field"), ask(svc, "get_field", level=2)
    assert fine["level"] == 0 and fine["factor"] == 1 and fine["shape"] == [64, 80]
    f = levels[2]["factor"]
    assert top["level"] == 2 and top["factor"] == f and top["shape"] == levels[2]["shape"]
    assert math.isclose(top["resolution"], 0.1 * f) and top["converged"] == levels[2]["converged"]
    log_v, _ = P.unpack_field(top)
    assert log_v[60 // f, 70 // f] == 0.0                      # the goal's coarse cell
    for bad, reason in ((3, "bad_value"), (-1, "bad_value"), ("1", "wrong_type"), (True, "wrong_type")):
        r = ask(svc, "get_field", level=bad)
        assert r["type"] == "error" and r["reason"] == reason, (bad, r)


def test_unhandled_exceptions_become_internal_errors(service, monkeypatch, capsys):
    monkeypatch.setattr(service.engine, "vector", lambda: 1 / 0)
    r = ask(service, "get_command", id=3)
    assert (r["type"], r["reason"], r["id"]) == ("error", "internal", 3)
    assert "ZeroDivisionError" in capsys.readouterr().err
    assert ask(service, "status")["type"] == "status_ok"
