"""spott-controller: the planner link's retry policy against a ROUTER socket the test
controls, the CLI's errors, and end-to-end runs with real processes on 127.0.0.1."""
from __future__ import annotations

import contextlib
import json
import math
import os
import queue
import re
import socket
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest
import zmq

from conftest import read_lines
from controller.launch import free_port
from controller.planner_link import PlannerLink
from harmonic_mpi import data
from harmonic_mpi.radio import Codec, load_key

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MAP = str(data.path(data.DEMO_FLOOR))
WORLD = str(data.path(data.DEMO_WORLD))


# -- the planner link ---------------------------------------------------------------

class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


@pytest.fixture
def router():
    ctx = zmq.Context()
    sock = ctx.socket(zmq.ROUTER)
    sock.linger = 0
    port = sock.bind_to_random_port("tcp://127.0.0.1")
    yield ctx, sock, f"tcp://127.0.0.1:{port}"
    sock.close(linger=0)
    ctx.term()


def _recv(sock, timeout_ms=1000):
    assert sock.poll(timeout_ms), "no request arrived"
    ident, payload = sock.recv_multipart()
    return ident, msgpack.unpackb(payload, raw=False)


def _reply(sock, ident, req, **fields):
    sock.send_multipart([ident, msgpack.packb({"v": 1, "type": req["type"] + "_ok",
                                                "id": req["id"], **fields})])


def _poll_until(link, pred, timeout=1.0):
    end = time.monotonic() + timeout
    got = []
    while time.monotonic() < end:
        got += link.poll()
        if pred(got):
            return got
        time.sleep(0.005)
    return got


def test_link_reply_and_timeout_resend(router):
    ctx, sock, ep = router
    clock = Clock()
    link = PlannerLink(ep, timeout=0.25, retries=3, context=ctx, clock=clock)
    try:
        rid = link.send("get_command")
        ident, req = _recv(sock)
        assert req["id"] == rid and req["type"] == "get_command"
        _reply(sock, ident, req, direction=[1.0, 0.0])
        got = _poll_until(link, lambda g: g)
        assert got[0][0] == "get_command" and got[0][1]["direction"] == [1.0, 0.0]
        assert link.up and link.ok(1.0) and not link.outstanding("get_command")
        # no reply: after the timeout the same request goes again on a fresh socket
        rid = link.send("set_goal", x=1.0, y=2.0)
        _recv(sock)                        # the first try, not answered
        old = link.sock
        clock.t += 0.3
        link.poll()
        assert link.sock is not old and link.resends == 1 and link.up
        ident, req = _recv(sock)
        assert req["id"] == rid and req["type"] == "set_goal"
        _reply(sock, ident, req, changed=True, map_version=1)
        got = _poll_until(link, lambda g: g)
        assert got[0][1]["map_version"] == 1 and link.failures == 0
    finally:
        link.close()


def test_link_down_then_probe_and_reconnect(router):
    ctx, sock, ep = router
    clock = Clock()
    link = PlannerLink(ep, timeout=0.25, retries=2, reconnect=1.0, context=ctx, clock=clock)
    try:
        link.send("get_command")
        _recv(sock)
        clock.t += 0.3
        link.poll()                        # first timeout: resend
        _recv(sock)
        clock.t += 0.3
        link.poll()                        # second: down, and a status probe goes out
        assert not link.up and not link.ok(10.0) and link.downs == 1
        assert link.send("get_command") is None          # nothing is sent while down
        ident, req = _recv(sock)
        assert req["type"] == "status"
        clock.t += 1.1                     # unanswered: a fresh socket and a new probe
        link.poll()
        ident, req = _recv(sock)
        assert req["type"] == "status"
        _reply(sock, ident, req)
        _poll_until(link, lambda g: link.up)
        assert link.up and link.reconnected and link.reconnects == 1
    finally:
        link.close()


# -- the CLI ------------------------------------------------------------------------

@pytest.fixture
def key_file(tmp_path):
    p = tmp_path / "radio.key"
    p.write_text(os.urandom(32).hex())
    return str(p)


def _controller_cmd(*extra):
    return [sys.executable, "-m", "controller.main", *extra]


@pytest.mark.parametrize("args, words", [
    (["--robot", "127.0.0.1:9", "--map", MAP, "--goal", "18", "3"], "--planner"),
    (["--planner", "tcp://127.0.0.1:9", "--robot", "nope", "--map", MAP, "--goal", "18", "3"], "HOST:PORT"),
    (["--planner", "tcp://127.0.0.1:9", "--robot", "127.0.0.1:9", "--map", "/no/such.yaml",
      "--goal", "18", "3"], "no/such"),
    (["--planner", "tcp://127.0.0.1:9", "--robot", "127.0.0.1:9", "--map", MAP,
      "--goal", "99", "3"], "outside"),
    (["--planner", "tcp://127.0.0.1:9", "--robot", "127.0.0.1:9", "--map", MAP,
      "--goal", "18", "3", "--rules", "/no/rules.yaml"], "rules"),
])
def test_bad_arguments_exit_1_with_one_line(args, words, key_file):
    r = subprocess.run(_controller_cmd(*args, "--key-file", key_file), capture_output=True,
                       text=True, timeout=30, cwd=ROOT)
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("spott-controller: error:") and words in lines[0]


def test_bad_key_exits_1(tmp_path):
    bad = tmp_path / "bad.key"
    bad.write_text("xyz")
    r = subprocess.run(_controller_cmd("--planner", "tcp://127.0.0.1:9", "--robot", "127.0.0.1:9",
                                       "--map", MAP, "--goal", "18", "3", "--key-file", str(bad)),
                       capture_output=True, text=True, timeout=30, cwd=ROOT)
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1


# -- end to end ---------------------------------------------------------------------

class Procs:
    """Processes whose stderr a thread reads into ``p.lines`` (a queue), so that every
    wait for a line has a bound and no pipe fills up."""

    def __init__(self):
        self.procs = []

    def start(self, cmd, **kw):
        p = read_lines(subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                        text=True, cwd=ROOT, **kw))
        self.procs.append(p)
        return p

    def kill_all(self):
        for p in self.procs:
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)


@pytest.fixture
def procs():
    ps = Procs()
    yield ps
    ps.kill_all()


def _wait_line(proc, pattern, timeout=30.0):
    end = time.monotonic() + timeout
    while (left := end - time.monotonic()) > 0:
        try:
            line = proc.lines.get(timeout=left)
        except queue.Empty:
            break
        if line is None:
            proc.wait(timeout=10)
            raise AssertionError(f"{proc.args[:3]} exited {proc.returncode}")
        m = re.search(pattern, line)
        if m:
            return m
    raise AssertionError(f"no {pattern!r} from {proc.args[:3]} within {timeout} s")


def _planner(procs, port):
    p = procs.start([sys.executable, "-m", "harmonic_mpi.cli.serve", "--map", MAP,
                     "--bind", f"tcp://127.0.0.1:{port}", "--radius", "0.25", "--levels", "3",
                     "--solver", "rbgs"])
    _wait_line(p, r"serving")
    return p


def _robot(procs, world, key_file):
    p = procs.start([sys.executable, "-m", "sim_robot.server", "--world", world, "--bind",
                     "127.0.0.1:0", "--start", "1.0", "6.0", "0", "--key-file", key_file])
    return _wait_line(p, r"listening on ([\d.]+:\d+)").group(1)


def _robot_x(robot, key_file, past, timeout=40.0):
    """Poll the robot's status (signed ``status`` requests, every 0.5 s) until its
    true x is past ``past``; each request makes this test the telemetry peer until
    the controller's next command, at most 0.1 s later."""
    codec = Codec(load_key(key_file), sender=3)
    host, port = robot.rsplit(":", 1)
    end = time.monotonic() + timeout
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(0.5)
        while time.monotonic() < end:
            sock.sendto(codec.pack("status", {}), (host, int(port)))
            try:
                while (pkt := codec.try_unpack(sock.recv(65536))) is None \
                        or pkt.kind != "status":
                    pass                        # telemetry sent here meanwhile
            except OSError:                     # no answer within 0.5 s: ask again
                continue
            if pkt.body["true_pose"][0] > past:
                return pkt.body
            time.sleep(0.5)
    raise AssertionError(f"the robot did not pass x = {past} within {timeout} s")


def _controller(procs, port, robot, key_file, goal, json_file, timeout):
    return procs.start(_controller_cmd("--planner", f"tcp://127.0.0.1:{port}", "--robot", robot,
                                       "--map", MAP, "--goal", *map(str, goal), "--key-file",
                                       key_file, "--timeout", str(timeout), "--json", json_file))


def _finish(proc, timeout):
    proc.wait(timeout=timeout)
    out = proc.stdout.read()                    # the summary line; stderr has its thread
    summary = json.loads(out.strip().splitlines()[-1])
    return proc.returncode, summary


def _run_to_goal(procs, key_file, tmp_path, world, timeout):
    """Planner, robot in ``world`` and controller to (18, 3): (summary, full JSON)."""
    port = free_port()
    _planner(procs, port)
    robot = _robot(procs, world, key_file)
    out = tmp_path / "run.json"
    ctl = _controller(procs, port, robot, key_file, (18.0, 3.0), str(out), timeout)
    rc, s = _finish(ctl, timeout + 20)
    assert rc == 0 and s["reached"] and s["collisions"] == 0, s
    import socket
    assert s["planner_hosts"] == [socket.gethostname()], s    # one process, here
    return s, json.loads(out.read_text())


@pytest.fixture(scope="module")
def crate_run(tmp_path_factory):
    """One run to (18, 3) in the world with the crate the map lacks, which every check
    of a whole run below reads: (summary, full JSON)."""
    tmp = tmp_path_factory.mktemp("crate")
    key = tmp / "radio.key"
    key.write_text(os.urandom(32).hex())
    ps = Procs()
    try:
        yield _run_to_goal(ps, str(key), tmp, WORLD, 90)
    finally:
        ps.kill_all()


@pytest.mark.slow
def test_reaches_the_goal_without_collision(crate_run):
    s, full = crate_run
    x, y = full["trajectory"][-1][1:3]
    assert abs(x - 18.0) < 0.35 and abs(y - 3.0) < 0.35
    assert s["levels_used"] and s["commands"] > 0 and s["telemetry"]["rejected"] == 0


@pytest.mark.slow
def test_an_obstacle_missing_from_the_map_is_found_and_avoided(crate_run):
    """The crate in the hallway is not on the planner's map: sonar finds it, the
    controller tells the planner, and the robot goes round it."""
    s, full = crate_run
    assert s["replans"] > 0
    assert any(9.3 <= x <= 10.7 and 5.9 <= y <= 7.1 for x, y in full["obstacles"])
    # it passed the crate below it, never through it
    beside = [(x, y) for _, x, y, _ in full["trajectory"] if 9.4 <= x <= 10.6]
    assert beside and all(y < 6.2 - 0.2 for _, y in beside), beside[:3]


@pytest.mark.slow
def test_planner_killed_robot_stops_then_state_resent(procs, key_file, tmp_path):
    port = free_port()
    planner = _planner(procs, port)
    robot = _robot(procs, WORLD, key_file)
    out = tmp_path / "run.json"
    ctl = _controller(procs, port, robot, key_file, (8.0, 6.0), str(out), 60)
    _robot_x(robot, key_file, past=2.5)               # moving along the hallway
    killed = time.time()
    planner.kill()
    planner.wait(timeout=10)
    time.sleep(3.0)
    _planner(procs, port)                             # the same port again
    rc, s = _finish(ctl, 70)
    assert rc == 0 and s["reached"] and s["collisions"] == 0, s
    assert s["planner_reconnects"] >= 1
    full = json.loads(out.read_text())
    t_kill = killed - full["started_unix"]
    moving = [t for t, v, w in full["speeds"] if t < t_kill and abs(v) > 0.1]
    assert moving, "the robot was not moving when the planner was killed"
    stopped = [t for t, v, w in full["speeds"] if t_kill < t < t_kill + 3.0 and v == 0.0]
    print("stopped after", stopped[0] - t_kill if stopped else None, "s")
    assert stopped and stopped[0] - t_kill <= 2.0, (stopped[:1], t_kill)
    assert [e for e in full["events"] if e[1] == "planner-down"]


# -- the sonar filters (in-process: the simulated robot, no sockets used) -------------

@contextlib.contextmanager
def _offline(key_file):
    """A controller on the demo floor with no planner or robot behind its sockets."""
    from controller.main import Controller, build_parser
    args = build_parser().parse_args(["--planner", "tcp://127.0.0.1:9", "--robot", "127.0.0.1:9",
                                      "--map", MAP, "--goal", "18", "3", "--key-file", key_file])
    ctl = Controller(args)
    try:
        yield ctl
    finally:
        ctl.link.close()
        ctl.udp.close()
        ctl.ctx.term()


def _drive(world_file, key_file, ticks=150):
    from sim_robot.robot import Robot, World
    with _offline(key_file) as ctl:
        robot = Robot(World.load(world_file), (1.0, 5.8, 0.0), seed=0)
        robot.command(0.4, 0.0)
        sent = []
        for _ in range(ticks):
            for _ in range(5):
                robot.step(0.02)
            added, _ = ctl.sonar.learn(robot.odom, robot.sonar())
            sent += ctl.sonar.to_world(added)
        return sent


def test_no_phantom_obstacles_in_the_known_hallway(key_file):
    assert _drive(MAP, key_file) == []


@pytest.mark.slow
def test_passes_under_the_crate_leave_no_phantom_in_the_passage_below_it(key_file):
    """Up and down the hallway under the crate, 30 times.  An edge ray of a cone that
    meets the crate's corner, its echo put on the far side of the axis, once left a
    phantom cell in the passage between crate and door (in 12 of these 29 passes, 82
    of 99 in a longer drive).  Padded, it blocked the passage and the door beside it:
    the hour's soak stood 330 s at the west jamb.  Readings the map explains now
    clear along their axes, and no pass leaves one."""
    from sim_robot.robot import Robot, World
    rng = np.random.default_rng(0)
    with _offline(key_file) as ctl:
        robot = Robot(World.load(WORLD), (7.0, 5.6, 0.0), seed=1)
        passage = [ctl.mapdb.cell(x, y) for x in np.arange(7.05, 13.0, 0.1)
                   for y in np.arange(5.05, 6.1, 0.1)]          # crate: y 6.2-6.8
        held = []
        for k in range(30):
            y, th = rng.uniform(5.3, 5.9), (0.0 if k % 2 == 0 else math.pi)
            for x in np.arange(7.0, 13.0, 0.05)[::1 if k % 2 == 0 else -1]:
                robot.x, robot.y, robot.theta = x, y + rng.normal(0, 0.03), th + rng.normal(0, 0.2)
                ctl.sonar.learn((robot.x, robot.y, robot.theta), robot.sonar())
            held += [(k, c) for c in passage if ctl.sonar.sent[c[1], c[0]]]
        assert held == [], held[:5]
        found = ctl.sonar.to_world(ctl.sonar.sent_cells())
        assert any(9.6 <= x <= 10.4 and 6.2 <= y <= 6.8 for x, y in found)   # the crate still is


def test_the_crate_is_found_near_where_it_is(key_file):
    sent = _drive(WORLD, key_file, ticks=200)       # up to x = 9.0 m
    assert sent
    for x, y in sent:       # the crate: x 9.6-10.4, y 6.2-6.8; a 25-degree cone places
        # an echo up to ~0.5 m to the side of the surface at the 2.5 m range used
        assert 9.1 <= x <= 10.9 and 5.7 <= y <= 7.3, (x, y)


def test_a_views_rect_added_once_removed_once_and_the_sonars_finds_told_again(key_file):
    """Controller.add_rect / remove_rect, the views' only way in: a rect held once, taken
    away once, each an event; the sonar's cells inside it go to the planner again."""
    from controller.main import Controller, build_parser
    args = build_parser().parse_args(["--planner", "tcp://127.0.0.1:9", "--robot", "127.0.0.1:9",
                                      "--map", MAP, "--goal", "18", "3", "--key-file", key_file])
    ctl = Controller(args)
    ctl.t0 = 0.0
    try:
        rect = [5.0, 2.0, 5.5, 2.5]
        assert ctl.add_rect(list(rect), 1.0) and not ctl.add_rect(list(rect), 1.5)
        assert ctl.user_rects == [rect] and ctl.link.outstanding("add_obstacles")
        cx, cy = ctl.mapdb.cell(5.2, 2.2)
        ctl.sonar.sent[cy, cx] = True                  # the sonar found a cell inside the rect
        ctl.link.pending.clear()                 # nothing outstanding: what follows is remove's
        assert ctl.remove_rect(list(rect), 2.0) and not ctl.remove_rect(list(rect), 2.5)
        assert ctl.user_rects == [] and ctl.link.outstanding("remove_obstacles")
        assert ctl.link.outstanding("add_obstacles")           # the found cell, told again
        assert [e[1] for e in ctl.events] == ["obstacle-added", "obstacle-removed"]
        ctl.set_goal(8.0, 6.0, 3.0)
        assert ctl.goal == (8.0, 6.0) and ctl.goals[-1] == [3.0, 8.0, 6.0]
        assert ctl.link.outstanding("set_goal")
    finally:
        ctl.link.close()
        ctl.udp.close()
        ctl.ctx.term()


def test_front_range_leaves_out_echoes_beside_the_path():
    from controller.main import Controller
    ring = [6.5] * 16
    ring[1] = 0.6                        # a wall beside the path on the left
    assert Controller._front_range(ring) == 6.5
    ring[0] = 0.2                        # something dead ahead
    assert Controller._front_range(ring) == 0.2
    ring = [6.5] * 16
    ring[15] = 0.05                      # axis point 0.1 m beside the heading line: in the path
    assert Controller._front_range(ring) == 0.05


# -- harmonic-planner --radius: the world's padding of added cells ----------------------

def test_planner_world_pads_added_cells_and_takes_them_back():
    import numpy as np
    from harmonic_mpi.maps import OccupancyGrid
    from harmonic_mpi.service.protocol import ProtocolError
    from harmonic_mpi.service.state import ServiceState
    w = ServiceState(OccupancyGrid(np.zeros((20, 20), bool), 0.1, (0.0, 0.0)), radius_cells=2.5)
    assert w.add_obstacles(w.mask(cells=[(1.05, 1.05)]))
    grown = w.blocked()
    assert grown.sum() == 21                       # the cells within 2.5 cells of the centre
    with pytest.raises(ProtocolError):
        w.set_goal(1.25, 1.05)                     # inside the padding
    assert not w.add_obstacles(w.mask(cells=[(1.05, 1.05)]))   # the same again: no change
    assert w.remove_obstacles(w.mask(cells=[(1.05, 1.05)]))
    assert not w.blocked().any()


def test_each_new_bump_is_placed_and_the_history_stays_bounded(key_file):
    """The robot's collision count, as telemetry brings it: each rise is kept with the
    pose (``collisions_at``), a repeat of the same count is not; the trajectory keeps
    every pose of a short run."""
    from controller.main import Controller, build_parser
    args = build_parser().parse_args(["--planner", "tcp://127.0.0.1:9", "--robot", "127.0.0.1:9",
                                      "--map", MAP, "--goal", "18", "3", "--key-file", key_file])
    ctl = Controller(args)
    ctl.t0 = 0.0
    try:
        for k, bumps in enumerate([0, 0, 1, 1, 1, 3]):
            ctl.pending_tele.append((float(k), {"pose": [1.0 + k, 6.0, 0.0], "sonar": [2.0] * 16,
                                                "collisions": bumps}))
            ctl._take_telemetry(float(k))
        assert ctl.run_stats.collisions == 3
        assert list(ctl.collisions_at) == [[2.0, 3.0, 6.0], [5.0, 6.0, 6.0]]
        assert [p[1] for p in ctl.trajectory] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    finally:
        ctl.link.close()
        ctl.udp.close()
        ctl.ctx.term()
