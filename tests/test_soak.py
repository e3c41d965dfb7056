"""scripts/soak.py for three minutes, as CI can afford (the hour's run is the
script's own, docs/demo.md "Soak"): the demo floor driven from goal to goal through
the controller's view endpoint, obstacles added and taken away, the radio at 10%
loss, and a slave killed twice.  Every process's descriptors and threads stay flat,
its memory within the bound, the robot collides with nothing, reaches every
reachable goal but the last, and the planner job is restarted once per kill."""
import json
import subprocess
import sys

import pytest

from conftest import ROOT, tool

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not (tool("spott-demo") and tool("mpiexec")),
                                 reason="needs the installed spott-demo and mpiexec")]


def test_a_three_minute_soak_with_two_kills(tmp_path):
    out, png = tmp_path / "soak.json", tmp_path / "soak.png"
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "soak.py"), "--minutes", "3",
                        "--kill-every", "70", "--sample-every", "5", "--json", str(out),
                        "--png", str(png)], capture_output=True, text=True, timeout=420)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(out.read_text())
    t, run = got["targets"], got["run"]
    assert run["exit"] == 0 and run["refused"] == [], (run["exit"], run["refused"], run["demo_stderr_tail"])
    assert len(run["kills"]) == 2 and t["restarts"]["pass"], t["restarts"]
    assert t["collisions"]["pass"], t["collisions"]
    assert t["goals_reached"]["of"] >= 2 and t["goals_reached"]["pass"], run["goals"]
    assert t["fds_threads_flat"]["pass"] and t["rss"]["pass"], t["growth"]
    roles = set(t["growth"])
    assert {"spott-controller", "sim-robot", "radio-link", "harmonic-supervise",
            "planner rank 0", "planner rank 1", "planner rank 2"} <= roles, roles
    assert any(not g["reachable"] for g in run["goals"]) and run["obstacles"], run["goals"]
    assert t["unreachable_refused"]["pass"], t["unreachable_refused"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
