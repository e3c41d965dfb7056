"""spott-demo: the launcher, with real processes on loopback (docs/demo.md)."""
import json
import os
import queue
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import rank_worker, read_lines

ROOT = Path(__file__).resolve().parents[1]
DEMO = [sys.executable, "-m", "controller.demo"]
SUMMARY_KEYS = {"reached", "seconds", "distance_m", "collisions", "commands", "levels_used",
                "link", "replans", "deadline_misses", "ticks", "goal", "loop_ms", "rules",
                "planner_reconnects", "planner_supervisor", "planner_errors", "no_direction",
                "last_pose", "collisions_at"}

# A stand-in for spott-controller in the tests of the launcher's process handling
# (signals, a child that dies): it checks its CLI and sleeps. The summary is tested
# with the real controller.
FAKE = textwrap.dedent("""\
    #!{python}
    import argparse, time
    p = argparse.ArgumentParser()
    p.add_argument("--planner", required=True); p.add_argument("--robot", required=True)
    p.add_argument("--map", required=True); p.add_argument("--goal", nargs=2, type=float)
    p.add_argument("--key-file"); p.add_argument("--timeout", type=float)
    p.add_argument("--json")
    a = p.parse_args()
    assert len(open(a.key_file).read().strip()) == 64
    time.sleep(600)
""")


def _env(fake_dir=None):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.pop("DISPLAY", None)
    if fake_dir is not None:
        env["PATH"] = str(fake_dir) + os.pathsep + env["PATH"]
    return env


@pytest.fixture
def fake_dir(tmp_path):
    d = tmp_path / "bin"
    d.mkdir()
    exe = d / "spott-controller"
    exe.write_text(FAKE.format(python=sys.executable))
    exe.chmod(0o755)
    return d


def _alive(pid: int) -> bool:
    """Whether ``pid`` is a live (not zombie) process, from /proc."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return False
    return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")


def _pids(stderr: str) -> dict:
    return {m.group(1): int(m.group(2))
            for m in re.finditer(r"started (\S+) \(pid (\d+)\)", stderr)}


def _no_orphans(pids: dict, within: float = 3.0):
    end = time.monotonic() + within
    while time.monotonic() < end and any(_alive(p) for p in pids.values()):
        time.sleep(0.05)
    left = {n: p for n, p in pids.items() if _alive(p)}
    for p in left.values():                     # clean up before failing
        os.kill(p, signal.SIGKILL)
    assert not left, f"orphans: {left}"


def _run(args, env=None, timeout=60):
    return subprocess.run(DEMO + args, cwd=ROOT, env=env or _env(), capture_output=True,
                          text=True, timeout=timeout)


def _why(r, out_json) -> str:
    """A failed run's stderr, summary line and --json summary (its rules and the
    planner's errors say what the run was doing when it fell short)."""
    summary = out_json.read_text() if out_json.exists() else "(no --json written)"
    return f"{r.stderr[-2000:]}\nstdout: {r.stdout[-500:]}\njson: {summary}"


@pytest.mark.parametrize("args, words", [
    (["--bogus"], "unrecognized"),
    (["--loss", "1.5"], "--loss"),
    (["--latency", "-1"], "--latency"),
    (["--start", "1", "2"], "--start"),
    (["--goal", "1", "nan"], "--goal"),
    (["--timeout", "0"], "--timeout"),
    (["--ranks", "0"], "--ranks"),
    (["--window", "2"], "--window"),
])
def test_bad_arguments_one_line_exit_1(args, words):
    r = _run(args, timeout=20)
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("spott-demo: error:") and words in lines[0]
    assert r.stdout == ""


@pytest.mark.parametrize("option, name", [("--map", "harmonic-planner"), ("--world", "sim-robot")])
def test_start_failure_names_the_process_and_leaves_no_orphans(tmp_path, fake_dir, option, name):
    r = _run([option, str(tmp_path / "missing.yaml")], env=_env(fake_dir), timeout=60)
    assert r.returncode == 1
    err = [s for s in r.stderr.splitlines() if "error" in s]
    assert len(err) == 1 and name in err[0] and "missing.yaml" in err[0], r.stderr
    pids = _pids(r.stderr)
    assert name in pids
    _no_orphans(pids)


def _start_demo(env, timeout=60.0):
    """spott-demo running the whole loop (fake controller), and the PIDs it started.
    A thread reads its stderr into ``p.lines``, so that the wait has a bound."""
    p = read_lines(subprocess.Popen(DEMO, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.PIPE, text=True))
    err, end = [], time.monotonic() + timeout
    try:
        while not err or "running to" not in err[-1]:    # until the whole loop runs
            line = p.lines.get(timeout=max(0.0, end - time.monotonic()))
            assert line is not None, f"spott-demo exited before the loop ran: {''.join(err)}"
            err.append(line)
    except (queue.Empty, AssertionError):
        p.kill()
        p.wait(10)
        _no_orphans(_pids("".join(err)))
        raise AssertionError(f"spott-demo: no 'running to' within {timeout} s: {''.join(err)}")
    return p, _pids("".join(err))


def _stop_demo(p, sig, timeout):
    """Send ``sig`` to spott-demo; its stderr after that and the seconds it took to exit."""
    t0 = time.monotonic()
    try:
        p.send_signal(sig)
        p.wait(timeout)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    rest = []
    while (line := p.lines.get(timeout=10)) is not None:     # the stream ends at exit
        rest.append(line)
    return "".join(rest), time.monotonic() - t0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_stops_everything(fake_dir, sig):
    p, pids = _start_demo(_env(fake_dir))
    assert set(pids) == {"harmonic-planner", "sim-robot", "radio-link", "spott-controller"}
    time.sleep(0.5)
    rest, took = _stop_demo(p, sig, 15)
    assert p.returncode == 130
    assert f"interrupted ({sig.name})" in rest
    assert took < 8, took
    _no_orphans(pids)


def test_a_process_that_dies_is_named(fake_dir):
    p, pids = _start_demo(_env(fake_dir))
    os.kill(pids["radio-link"], signal.SIGKILL)
    rest, _ = _stop_demo(p, 0, 20)              # signal 0: only wait
    assert p.returncode == 1
    assert re.search(r"radio-link died unexpectedly with status -9", rest), rest
    _no_orphans(pids)


@pytest.mark.exclusive
@pytest.mark.slow
def test_summary_json_and_png_of_a_short_run(tmp_path):
    """The real controller, 2 m down the hallway, started as --live starts it (the robot
    on a port picked for it; no display here, so no window): the printed line and the
    --json summary say the same, from the processes' own counts."""
    out_json, png = tmp_path / "demo.json", tmp_path / "demo.png"
    r = _run(["--goal", "3", "6", "--json", str(out_json), "--png", str(png), "--live",
              "--timeout", "60"], timeout=150)
    assert r.returncode == 0, _why(r, out_json)
    assert "--live needs a display" in r.stderr
    _no_orphans(_pids(r.stderr))
    s = json.loads(out_json.read_text())
    assert set(s) == SUMMARY_KEYS
    from controller.demo import summary_line
    assert r.stdout.strip().splitlines() == [summary_line(s)]
    assert s["reached"] is True and s["collisions"] == 0 and s["collisions_at"] == []
    assert 1.5 <= s["distance_m"] < 4.0, s                # 2 m to go, 0.3 m tolerance
    assert np.hypot(s["last_pose"][1] - 3, s["last_pose"][2] - 6) < 0.35, s   # where it stopped
    assert s["commands"] > 0 and s["ticks"] > 0, s
    ms = s["loop_ms"]                                     # a tick works, then waits: < 100 ms
    assert 0 < ms["mean"] <= ms["p99"] <= ms["max"] < 100, ms
    assert s["goal"] == [3.0, 6.0]
    # the link's count of what the controller sent is the controller's own count
    assert s["link"]["sent"] == s["commands"] and s["link"]["lost"] == 0, s
    assert s["link"]["rejected"] == 0
    assert s["levels_used"] and sum(s["levels_used"].values()) > 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_link_summary_counts():
    from controller.demo import link_summary
    link = {"controller_to_robot": {"received": 10, "lost": 2, "overflow": 1},
            "robot_to_controller": {"received": 50, "lost": 5, "overflow": 0}}
    robot = {"codec": {"accepted": 7, "bad-signature": 1, "replayed": 2, "stale": 0}}
    assert link_summary(link, robot) == {"sent": 10, "lost": 8, "rejected": 3}
    assert link_summary(None, None) == {"sent": 0, "lost": 0, "rejected": 0}


@pytest.mark.slow
def test_full_run_over_a_lossy_link_reaches_the_goal(tmp_path):
    """The whole loop with the real controller, over a link that loses a fifth of its
    packets and delays the rest: the robot reaches the goal on the demo floor (its
    world holds a crate the map lacks) with no collision.  (The lossless link is the
    default of every other drive: the window's below, the controller's, the compose
    demo's and the namespace hosts'.)"""
    out_json, png = tmp_path / "demo.json", tmp_path / "demo.png"
    r = _run(["--loss", "0.2", "--latency", "0.05", "--seed", "3", "--timeout", "240",
              "--json", str(out_json), "--png", str(png)], timeout=300)
    assert r.returncode in (0, 3), _why(r, out_json)
    _no_orphans(_pids(r.stderr))
    s = json.loads(out_json.read_text())
    assert set(s) == SUMMARY_KEYS
    assert s["link"]["sent"] > 0, s["link"]
    assert s["link"]["lost"] > 0, s["link"]           # the loss was the link's, and counted
    assert s["link"]["rejected"] == 0, s["link"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert r.returncode == 0, _why(r, out_json)
    assert s["reached"] is True, s
    assert r.stdout.startswith("reached the goal in "), r.stdout
    assert s["collisions"] == 0, s
    assert s["replans"] > 0, s                        # the crate was found on the way


@pytest.mark.slow
def test_full_run_in_a_sliding_window_under_mpiexec_heals_a_killed_slave(tmp_path):
    """--window 64 --ranks 3 --supervise: mpiexec runs the planner under
    harmonic-supervise, rank 0 serving and two slaves relaxing the levels of a field
    that covers 6.4 x 6.4 m around the robot.  The goal, 17 m away, starts outside it
    and is projected onto the window's border along the room graph, and the window
    slides with the robot (its route spans 170 cells) until the goal is inside; the
    finest level steers in the end.  Mid-drive a slave is killed (SIGKILL): the job
    is started again on the same endpoint, the controller resends what it knew, and
    the robot reaches the goal with no collision.  (The whole floor's field under
    mpiexec is the README's demo, .ci/run's, and the namespace hosts' drive.)"""
    out_json, png = tmp_path / "demo.json", tmp_path / "demo.png"
    tag = os.urandom(8).hex()
    p = read_lines(subprocess.Popen(
        DEMO + ["--window", "64", "--ranks", "3", "--supervise", "--json", str(out_json),
                "--png", str(png), "--timeout", "150"],
        cwd=ROOT, env={**_env(), "SPOTT_TEST_TAG": tag}, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True))
    err = []
    try:
        while not err or "running to" not in err[-1]:      # the whole loop runs
            line = p.lines.get(timeout=120)
            assert line is not None, "".join(err)
            err.append(line)
        time.sleep(4.0)                                     # mid-drive
        victim = rank_worker(tag, 2)
        os.kill(victim, signal.SIGKILL)
        out, _ = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    while (line := p.lines.get(timeout=10)) is not None:
        err.append(line)
    r = subprocess.CompletedProcess(p.args, p.returncode, out, "".join(err))
    assert r.returncode == 0, _why(r, out_json)
    pids = _pids(r.stderr)
    assert "harmonic-planner" in pids
    _no_orphans(pids)
    s = json.loads(out_json.read_text())
    assert s["reached"] is True, s
    assert s["collisions"] == 0, s
    sup = s["planner_supervisor"]             # the planner's status at the end
    assert sup["restarts"] == 1 and sup["last_cause"].startswith(f"lost rank 2 (pid {victim} on "), sup
    assert s["distance_m"] > 17.0, s
    assert s["replans"] > 0, s
    assert s["levels_used"].get("0", 0) > 0, s        # the finest level steered
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
