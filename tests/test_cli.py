"""``harmonic-plan`` as a user runs it: exit codes, JSON shape, files, bad input."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest
import yaml
from PIL import Image

from conftest import OFFICE, tool

CMD = [tool("harmonic-plan")] if tool("harmonic-plan") else \
    [sys.executable, "-m", "harmonic_mpi.cli.plan"]


def run(*args):
    return subprocess.run(CMD + [str(a) for a in args], capture_output=True, text=True, timeout=120)


def one_line_error(proc, *fragments):
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for f in fragments:
        assert f in lines[0], (f, lines[0])


def test_json_shape_and_path(tmp_path):
    png, field = tmp_path / "p.png", tmp_path / "f.npy"
    proc = run(OFFICE, "--start", 3, 3, "--goal", 90, 60, "--png", png, "--save-field", field)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    for key, typ in [("reachable", bool), ("path", list), ("length", float), ("smooth_path", list),
                     ("solver", str), ("sweeps", int), ("solve_seconds", float), ("grid", list)]:
        assert isinstance(out[key], typ), key
    # multigrid solves a grid of at most 60000 relaxing cells directly, and says so
    assert out["reachable"] and out["grid"] == [96, 64] and out["solver"] == "multigrid"
    assert out["solved_by"] == "direct" and len(out["notes"]) == 1 and "solved directly" in out["notes"][0]
    assert out["path"][0] == [3, 3] and out["path"][-1] == [90, 60]
    steps = np.abs(np.diff(np.array(out["path"]), axis=0)).sum(axis=1)
    assert out["length"] == pytest.approx(sum(math.sqrt(2) if s == 2 else 1 for s in steps))
    assert out["smooth_path"][0] == [3, 3] and out["smooth_path"][-1] == [90, 60]
    assert Image.open(png).size[0] > 300
    f = np.load(field)
    assert f.shape == (64, 96) and f[60, 90] == 0.0 and np.isneginf(f[0, 0])


@pytest.mark.parametrize("solver", ["jacobi", "rbgs", "sor", "direct", "multigrid"])
def test_every_solver_gives_the_same_path(solver):
    proc = run(OFFICE, "--start", 3, 3, "--goal", 90, 60, "--solver", solver, "--tol", 1e-9)
    ref = run(OFFICE, "--start", 3, 3, "--goal", 90, 60)
    assert proc.returncode == 0 and ref.returncode == 0, proc.stderr + ref.stderr
    a, b = json.loads(proc.stdout), json.loads(ref.stdout)
    assert a["solver"] == solver and a["path"] == b["path"]


def test_unreachable_exit_2_json(tmp_path):
    b = np.zeros((20, 20), dtype=bool)
    b[:, 10] = True
    np.save(tmp_path / "wall.npy", b)
    proc = run(tmp_path / "wall.npy", "--start", 2, 2, "--goal", 15, 15)
    assert proc.returncode == 2
    out = json.loads(proc.stdout)
    assert out["reachable"] is False and out["path"] == []
    text = run(tmp_path / "wall.npy", "--start", 2, 2, "--goal", 15, 15, "--format", "text")
    assert text.returncode == 2 and "no path" in text.stdout


def test_text_format():
    proc = run(OFFICE, "--start", 3, 3, "--goal", 90, 60, "--format", "text")
    assert proc.returncode == 0 and "descent:" in proc.stdout and "solver multigrid" in proc.stdout
    assert "LU solves" in proc.stdout         # the office is small enough to be solved directly


def test_world_coordinates(tmp_path):
    """A ROS map at 0.05 m with an offset origin: --world takes metres."""
    img = np.full((40, 60), 254, dtype=np.uint8)
    img[:, 30] = 0
    img[20:23, 30] = 254                                 # a door in the wall
    Image.fromarray(img).save(tmp_path / "m.pgm")
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(
        {"image": "m.pgm", "resolution": 0.05, "origin": [-1.0, 2.0, 0.0], "negate": 0,
         "occupied_thresh": 0.65, "free_thresh": 0.196}))
    # cell (5, 35) has its centre at x = -1 + 5.5*0.05, y = 2 + (40-1-35+0.5)*0.05
    sx, sy = -1 + 5.5 * 0.05, 2 + 4.5 * 0.05
    gx, gy = -1 + 55.5 * 0.05, 2 + 35.5 * 0.05          # cell (55, 4)
    proc = run(tmp_path / "m.yaml", "--world", "--start", sx, sy, "--goal", gx, gy)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["start"] == [5, 35] and out["goal"] == [55, 4]
    wx, wy = out["world"]["path"][0]
    assert wx == pytest.approx(sx) and wy == pytest.approx(sy)


def test_radius_pads_obstacles():
    near_wall = run(OFFICE, "--start", 1, 1, "--goal", 90, 60, "--radius", 1.5)
    one_line_error(near_wall, "start (1, 1)", "blocked", "padding")
    ok = run(OFFICE, "--start", 4, 4, "--goal", 88, 58, "--radius", 1.5)
    assert ok.returncode == 0, ok.stderr


@pytest.mark.parametrize("args, fragments", [
    (["missing.map", "--start", 1, 1, "--goal", 2, 2], ["missing.map"]),
    ([OFFICE, "--start", 500, 1, "--goal", 2, 2], ["start (500, 1)", "outside"]),
    ([OFFICE, "--start", 3, 3, "--goal", -1, 2], ["goal (-1, 2)", "outside"]),
    ([OFFICE, "--start", 0, 0, "--goal", 3, 3], ["start (0, 0)", "blocked"]),
    ([OFFICE, "--start", 3.5, 3, "--goal", 3, 3], ["integers"]),
    ([OFFICE, "--start", 3, 3, "--goal", 4, 4, "--kernel", 7], ["kernel"]),
    ([OFFICE, "--start", 3, 3, "--goal", 4, 4, "--solver", "magic"], ["solver"]),
    ([OFFICE, "--start", 3, 3], ["--goal"]),
    ([OFFICE, "--start", "a", 3, "--goal", 4, 4], ["--start"]),
    ([OFFICE, "--start", 3, 3, "--goal", 4, 4, "--radius", -1], ["--radius"]),
    ([OFFICE, "--start", 3, 3, "--goal", 4, 4, "--save-field", "f.txt"], [".npy"]),
    ([OFFICE, "--start", 3, 3, "--goal", 4, 4, "--png", "/nonexistent/dir/p.png"], ["cannot write"]),
    ([OFFICE, "--start", 3, 3, "--goal", 4, 4, "--levels", 0], ["--levels 0"]),
    ([OFFICE, "--start", 3, 3, "--goal", 4, 4, "--levels", 2, "--solver", "sor"], ["--levels 2", "rbgs"]),
    ([OFFICE, "--start", 3, 3, "--goal", 4, 4, "--window", 2], ["--window 2"]),
    ([OFFICE, "--start", 3, 3, "--goal", 4, 4, "--rooms", "r.json"], ["--rooms needs --window"]),
    ([OFFICE, "--start", 5, 31, "--goal", 90, 60, "--window", 40, "--rooms", "/nonexistent.json"],
     ["nonexistent.json"]),
    ([OFFICE, "--start", 3, 3, "--goal", 4, 4, "--rule", "vote"], ["--rule"]),
])
def test_bad_input_one_line_exit_1(args, fragments):
    one_line_error(run(*args), *fragments)


def test_bad_map_files(tmp_path):
    short = tmp_path / "short.map"
    short.write_text("type octile\nheight 3\nwidth 4\nmap\n....\n..\n....\n")
    one_line_error(run(short, "--start", 0, 0, "--goal", 1, 0), "short.map", "row 1")
    noheader = tmp_path / "nohead.map"
    noheader.write_text("type octile\nwidth 4\nmap\n....\n")
    one_line_error(run(noheader, "--start", 0, 0, "--goal", 1, 0), "nohead.map", "height")
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("image: nothere.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    one_line_error(run(bad_yaml, "--start", 0, 0, "--goal", 1, 0), "nothere.pgm")


@pytest.mark.parametrize("solver", ["direct", "rbgs", "multigrid"])
def test_levels_report_each_level(solver):
    proc = run(OFFICE, "--start", 5, 31, "--goal", 88, 58, "--levels", 3, "--solver", solver)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    levels = out["levels"]
    assert [lv["factor"] for lv in levels] == [1, 2, 4]
    assert [lv["shape"] for lv in levels] == [[96, 64], [48, 32], [24, 16]]
    assert all(lv["converged"] and lv["residual"] < 1e-6 for lv in levels)
    if solver == "rbgs":                      # coarse levels are smaller: fewer sweeps
        assert levels[2]["sweeps"] < levels[0]["sweeps"]
    assert out["sweeps"] == levels[0]["sweeps"] and out["arrived"]
    assert out["steering"]["level"] == 0
    (x0, y0), (x1, y1) = out["path"][:2]
    d = out["steering"]["direction"]
    assert np.dot(d, np.array([x1 - x0, y1 - y0]) / math.hypot(x1 - x0, y1 - y0)) > 0.7
    # the finest level is the single-level field: the same path
    ref = json.loads(run(OFFICE, "--start", 5, 31, "--goal", 88, 58).stdout)
    assert out["path"] == ref["path"]


def test_window_projects_a_far_goal_onto_its_border(tmp_path):
    proc = run(OFFICE, "--start", 5, 31, "--goal", 90, 60, "--window", 40, "--png", tmp_path / "w.png")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    win = out["window"]
    (x0, y0), (w, h) = win["origin"], win["size"]
    assert (w, h) == (40, 40) and x0 == 0 and y0 == 31 - 20
    assert not win["goal_inside"] and win["local_goal"]
    for x, y in win["local_goal"]:                       # on the window's border, free
        assert x in (x0, x0 + w - 1) or y in (y0, y0 + h - 1)
    for x, y in out["path"]:                             # global cells, inside the window
        assert x0 <= x < x0 + w and y0 <= y < y0 + h
    assert out["arrived"] and out["path"][-1] in win["local_goal"]
    assert out["path"][0] == [5, 31]
    assert (tmp_path / "w.png").stat().st_size > 1000


def test_window_with_the_goal_inside_is_the_plain_plan():
    out = json.loads(run(OFFICE, "--start", 5, 31, "--goal", 30, 33, "--window", 40).stdout)
    assert out["window"]["goal_inside"] and out["path"][-1] == [30, 33]
    assert out["path"][0] == [5, 31] and out["arrived"]


def test_window_room_graph_from_a_file(tmp_path):
    """A hand-written graph whose route leaves the window through the lower middle
    room's door (the extracted graph's leaves it along the hallway, to the right):
    the local goal follows the file."""
    graph = {"rooms": [{"id": 0, "name": "top and hallway", "rects": [[0, 0, 96, 36]]},
                       {"id": 1, "name": "lower middle room", "rects": [[17, 36, 32, 64]]},
                       {"id": 2, "name": "the rest below", "rects": [[0, 36, 17, 64], [32, 36, 96, 64]]}],
             "doors": [{"between": [0, 1], "cells": [[27, 35], [27, 36]]},
                       {"between": [1, 2], "cells": [[32, 60], [33, 60]]}]}
    path = tmp_path / "rooms.json"
    path.write_text(json.dumps(graph))
    a = json.loads(run(OFFICE, "--start", 5, 31, "--goal", 90, 60, "--window", 40).stdout)
    proc = run(OFFICE, "--start", 5, 31, "--goal", 90, 60, "--window", 40, "--rooms", path)
    assert proc.returncode == 0, proc.stderr
    b = json.loads(proc.stdout)
    assert all(x == 39 for x, _ in a["window"]["local_goal"])        # right border, hallway
    assert b["window"]["local_goal"] == [[28, 50], [29, 50], [30, 50], [31, 50]]   # bottom border
    assert b["arrived"] and b["path"][-1] in b["window"]["local_goal"]


def test_startup_imports_only_what_the_command_uses():
    """Importing harmonic-plan loads none of numba, scipy, matplotlib, mpi4py (their
    imports are most of a small plan's wall time); a plain plan that one LU serves
    then loads scipy (the direct solver) but not numba (its twins run,
    ``jit.without_numba``), matplotlib or mpi4py; one that relaxes loads numba."""
    heavy = ("numba", "scipy", "matplotlib", "mpi4py")
    probe = "import sys; print(sorted(m for m in {!r} if m in sys.modules))".format(heavy)
    code = "import harmonic_mpi.cli.plan; " + probe
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "[]", out.stdout + out.stderr
    code = ("from harmonic_mpi.cli.plan import main\n"
            f"main([{str(OFFICE)!r}, '--start', '3', '3', '--goal', '90', '60'])\n" + probe)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "['scipy']", out.stdout
    code = code.replace("'60'])", "'60', '--solver', 'sor'])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "['numba', 'scipy']", out.stdout
