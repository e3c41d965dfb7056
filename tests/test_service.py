"""``harmonic-planner`` as a real subprocess on tcp://127.0.0.1:0 (the port it took read
back from its serving line) over the
office map (0.1 m cells, a 48-cell window): answers before and after convergence,
obstacle events, a flood of bad messages, the field, exits, arguments and CURVE."""
import json
import math
import re
import shutil
import signal
import subprocess
import sys
import time

import msgpack
import numpy as np
import pytest
import zmq
import zmq.auth

from harmonic_mpi.cli.plan import main as plan_main
from harmonic_mpi.maps import load_map
from harmonic_mpi.service import protocol as P
from harmonic_mpi.service.client import Curve, PlannerClient, PlannerError, PlannerTimeout
from harmonic_mpi.service.engine import FieldEngine
from harmonic_mpi.service.server import Service, serve
from harmonic_mpi.window import SlidingWindow
from conftest import OFFICE, PLANNER_START_S as START_S, asked, start_planner, tool

RES, WINDOW = 0.1, 48
COMMAND = [tool("harmonic-planner")] if tool("harmonic-planner") else \
    [sys.executable, "-m", "harmonic_mpi.cli.serve"]
OPTIONS = ["--map", str(OFFICE), "--resolution", str(RES)]      # for the planner fixture
WINDOWED = OPTIONS + ["--window", str(WINDOW)]


@pytest.fixture(scope="module")
def grid():
    g = load_map(OFFICE)
    g.resolution = RES
    return g


@pytest.fixture(scope="module")
def served():
    """One planner on the windowed office map for the module, and a client of it."""
    p = start_planner(*WINDOWED)
    try:
        c = p.client()
        yield p, c
        c.close()
    finally:
        p.stop()


def at(grid, x, y):
    wx, wy = grid.cell_to_world(x, y)
    return {"x": wx, "y": wy}


def dealer(endpoint):
    s = zmq.Context.instance().socket(zmq.DEALER)
    s.linger = 0
    s.connect(endpoint)
    return s


def receive(sock, n, timeout=10.0):
    """n replies (last frame of each), waiting ``timeout`` at most in all."""
    out, deadline = [], time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        if sock.poll(100):
            out.append(msgpack.unpackb(sock.recv_multipart()[-1], raw=False))
    return out


def converge(c, limit_s=20.0):
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        cmd = c.request("get_command")
        if cmd["converged"]:
            return cmd
        time.sleep(0.01)
    raise AssertionError("the field did not converge")


def angle(a, b):
    return math.degrees(math.acos(max(-1.0, min(1.0, (a[0] * b[0] + a[1] * b[1])
                                                / math.hypot(*a) / math.hypot(*b)))))


START, GOAL = (10, 24), (30, 29)          # a room, then down through its door to the hallway


def test_a_command_pipelined_behind_set_goal_is_answered_before_the_field_converges(grid):
    """The real ``serve`` loop and Service, over ZeroMQ in process: set_robot, set_goal,
    get_command and shutdown queued together (inproc delivers at send), so the command
    is answered from the initial estimate with at most the one step a long burst
    allows, where the office window needs 3 to converge.  A planner in a subprocess
    cannot be made to find them queued together: a client descheduled for 6 ms between
    two sends is answered after the field converged (run S), rightly."""
    svc = Service(grid, FieldEngine(grid.blocked, window=WINDOW, levels=3))
    router = zmq.Context.instance().socket(zmq.ROUTER)
    router.linger = 0
    router.bind("inproc://pipelined")
    s = dealer("inproc://pipelined")
    try:
        for i, (kind, fields) in enumerate([("set_robot", {**at(grid, *START), "theta": 0.0}),
                                            ("set_goal", at(grid, *GOAL)), ("get_command", {}),
                                            ("shutdown", {})]):
            s.send(P.encode(P.request(kind, 100 + i, **fields)))
        serve(svc, router)                              # returns once shutdown is served
        replies = receive(s, 4)
    finally:
        s.close()
        router.close()
    assert [r["type"] for r in replies] == ["set_robot_ok", "set_goal_ok", "get_command_ok",
                                            "shutdown_ok"]
    early = replies[2]
    assert not early["converged"] and early["direction"] is not None and early["age"] >= 0
    assert math.isclose(math.hypot(*early["direction"]), 1.0)
    served_steps = svc.engine.steps       # a burst past BURST_S sweeps once before the next
    while svc.engine.iterating:
        svc.tick()
    assert served_steps <= 2 and svc.engine.steps >= 3      # the early answer is not vacuous


def test_command_before_and_after_convergence_follows_the_route(served, grid, capsys):
    p, c = served
    c.request("set_robot", **at(grid, *START), theta=0.0)
    c.request("set_goal", **at(grid, *GOAL))
    cmd = converge(c)
    assert cmd["level"] == 0 and not cmd["at_goal"]
    assert math.isclose(math.hypot(*cmd["direction"]), 1.0)
    # the single-process plan on the same window: its route and its steering vector
    assert plan_main([str(OFFICE), "--start", *map(str, START),
                      "--goal", *map(str, GOAL), "--window", str(WINDOW), "--levels", "3",
                      "--solver", "rbgs"]) == 0
    out = json.loads(capsys.readouterr().out)
    (x0, y0), (x1, y1) = out["path"][:2]
    first_step = (x1 - x0, -(y1 - y0))                     # cells (y down) -> world (y up)
    assert angle(cmd["direction"], first_step) < 45
    vx, vy = out["steering"]["direction"]
    assert angle(cmd["direction"], (vx, -vy)) < 3
    assert cmd["direction"][1] < -0.1                      # down the map, to the door


def test_obstacles_bump_the_version_and_restart_the_field(served, grid):
    p, c = served
    c.request("set_robot", theta=0.0, **at(grid, *START))
    c.request("set_goal", **at(grid, *GOAL))
    version = converge(c)["map_version"]
    box = [*grid.cell_to_world(20, 30), *grid.cell_to_world(21, 29)]      # in the hallway
    r = c.request("add_obstacles", rects=[box])
    assert r["changed"] and r["map_version"] == version + 1 and not r["converged"]
    cmd = c.request("get_command")
    assert cmd["map_version"] == version + 1 and cmd["direction"] is not None
    converge(c)
    r = c.request("remove_obstacles", rects=[box])
    assert r["changed"] and r["map_version"] == version + 2
    assert not c.request("add_obstacles", cells=[[*grid.cell_to_world(0, 0)]])["changed"]  # a wall


def bad_messages(grid):
    """(frames a DEALER sends, expected reason) for every kind of bad message."""
    ok = P.encode(P.request("status", 1))
    kinds = [
        ([b"\xc1\xc1"], "not_msgpack"), ([b""], "not_msgpack"),
        ([P.encode([1, 2, 3])], "not_map"),
        ([P.encode({"v": 9, "type": "status", "id": 1})], "bad_version"),
        ([P.encode({"v": 1, "type": "status"})], "missing_field"),
        ([P.encode({"v": 1, "type": "status", "id": "x"})], "wrong_type"),
        ([P.encode(P.request("fly", 1))], "unknown_type"),
        ([P.encode(P.request("status", 1, loud=1))], "unknown_field"),
        ([P.encode(P.request("set_goal", 1, x=float("nan"), y=1.0))], "non_finite"),
        ([P.encode(P.request("set_goal", 1, x=-5.0, y=1.0))], "outside_map"),
        ([P.encode(P.request("set_goal", 1, **at(grid, 0, 0)))], "blocked_cell"),
        ([b"\x00" * (P.MAX_FRAME + 10)], "too_large"),
        ([b"extra", ok], "bad_frame"), ([b"", b"", ok], "bad_frame"),
    ]
    return [kinds[i % len(kinds)] for i in range(500)]


def test_a_flood_of_bad_messages_is_answered_and_counted(served, grid):
    p, c = served
    before = c.request("status")["errors"]
    flood = bad_messages(grid)
    s = dealer(p.endpoint)
    try:
        for frames, _ in flood:
            s.send_multipart(frames)
        replies = receive(s, len(flood), timeout=20)
    finally:
        s.close()
    assert len(replies) == len(flood)
    assert [(r["type"], r["reason"]) for r in replies] == [("error", why) for _, why in flood]
    assert all(r["error"] and "\n" not in r["error"] for r in replies)
    errors = c.request("status")["errors"]
    for why in {w for _, w in flood}:
        assert errors.get(why, 0) - before.get(why, 0) == sum(w == why for _, w in flood), why
    cmd = c.request("get_command")
    assert cmd["type"] == "get_command_ok" and cmd["direction"] is not None


def test_get_field_is_the_window_around_the_robot(served, grid):
    p, c = served
    robot = (70, 40)
    c.request("set_robot", theta=1.0, **at(grid, *robot))
    c.request("set_goal", **at(grid, 88, 58))
    f = c.request("get_field")
    win = SlidingWindow(grid.blocked.shape, WINDOW)
    origin = win.centred_on(*robot)
    assert f["shape"] == [WINDOW, WINDOW] and f["origin"] == list(origin) and f["factor"] == 1
    assert f["resolution"] == RES
    log_v, blocked = P.unpack_field(f)
    x0, y0 = origin
    assert (blocked == grid.blocked[y0:y0 + WINDOW, x0:x0 + WINDOW]).all()
    assert np.isneginf(log_v[blocked]).all() and np.isfinite(log_v[robot[1] - y0, robot[0] - x0])
    assert c.request("status")["window"] == list(origin)


def test_shutdown_replies_then_exits_0(planner):
    p = planner(*OPTIONS)
    c = p.client()
    assert c.request("shutdown")["type"] == "shutdown_ok"
    c.close()
    assert p.proc.wait(timeout=10) == 0
    p.stop()
    out, err = p.output()
    status = json.loads(out.strip().splitlines()[-1])
    assert status["requests"]["shutdown"] == 1 and "Traceback" not in err


def test_without_map_the_bundled_demo_floor_is_served(planner):
    p = planner()                                   # no --map: the bundled floor
    c = PlannerClient(p.endpoint, timeout=START_S, retries=1)
    with pytest.raises(PlannerError) as e:          # 20 x 12 m: x = 25 m is outside
        c.request("set_goal", x=25.0, y=3.0)
    assert e.value.reply["reason"] == "outside_map" and "[0, 20)" in e.value.reply["error"]
    assert c.request("set_goal", x=18.0, y=3.0)["changed"] is True
    c.close()


@pytest.mark.parametrize("bind", ["tcp://127.0.0.1:0", "tcp://127.0.0.1:*"])
def test_a_port_of_its_choosing_is_named_in_the_serving_line_and_status(bind, planner):
    p = planner(*OPTIONS, endpoint=bind)
    host, port = p.endpoint.rsplit(":", 1)
    assert host == "tcp://127.0.0.1" and 0 < int(port) < 65536
    lines = [ln for ln in p.stderr if "serving" in ln]
    assert len(lines) == 1
    assert re.fullmatch(r"harmonic-planner: serving \S+ on tcp://127\.0\.0\.1:\d+", lines[0])
    with p.client() as c:
        st = c.request("status")
    assert st["endpoint"] == p.endpoint and st["window"] is None
    assert st["map"] == {"shape": [64, 96], "resolution": RES, "origin": [0.0, 0.0]}


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signals_exit_0_with_the_final_status(sig, planner):
    p = planner(*WINDOWED)                      # served: it answered a status
    p.proc.send_signal(sig)
    assert p.proc.wait(timeout=10) == 0
    p.stop()
    out, err = p.output()
    lines = out.strip().splitlines()
    assert len(lines) == 1 and json.loads(lines[0])["requests"]["status"] >= 1
    assert "Traceback" not in err


@pytest.mark.parametrize("args, words", [
    (["--bind", "tcp://0.0.0.0:0", "--map", str(OFFICE)], "not a loopback"),
    (["--bind", "tcp://*:0", "--map", str(OFFICE)], "--curve-dir"),
    (["--map", "/nonexistent.map"], "not found"),
    (["--map", str(OFFICE), "--resolution", "-1"], "--resolution"),
    (["--map", str(OFFICE), "--solver", "sor"], "needs mpiexec"),
    (["--map", str(OFFICE), "--solver", "jacobi"], "invalid choice"),
    (["--map", str(OFFICE), "--curve-dir", "/nonexistent"], "server.key_secret"),
    (["--map", str(OFFICE), "--bind", "tcp://127.0.0.1:notaport"], "--bind"),
    (["--map", str(OFFICE), "--grace-ms", "100.5"], "between 0 and 100"),
])
def test_bad_arguments_exit_1_with_one_line(args, words):
    if "--bind" not in args:
        args = args + ["--bind", "tcp://127.0.0.1:0"]
    r = subprocess.run(COMMAND + args, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("harmonic-planner: error:") and words in lines[0]


class _Watched(zmq.Context):
    """A context whose every socket has a monitor of its CURVE refusals from the start,
    attached before its connect: ``refused(timeout)`` waits for the first."""
    _monitors: list          # declared: pyzmq takes an undeclared attribute for an option

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self._monitors = []

    def socket(self, socket_type, **kw):
        sock = super().socket(socket_type, **kw)
        if socket_type == zmq.DEALER:           # not the monitor's own PAIR
            self._monitors.append(sock.get_monitor_socket(zmq.EVENT_HANDSHAKE_FAILED_AUTH))
        return sock

    def refused(self, timeout: float) -> bool:
        """The monitor hears only refusals, so any event within ``timeout`` s is one."""
        from zmq.utils.monitor import recv_monitor_message
        mon = self._monitors[0]
        if not mon.poll(int(timeout * 1e3)):
            return False
        recv_monitor_message(mon)
        return True


def test_curve_admits_only_authorised_clients(tmp_path, planner):
    keys, clients = tmp_path / "keys", tmp_path / "keys" / "clients"
    clients.mkdir(parents=True)
    zmq.auth.create_certificates(keys, "server")
    for who in ("alice", "mallory"):
        (tmp_path / who).mkdir()
        zmq.auth.create_certificates(tmp_path / who, who)
    shutil.copy(tmp_path / "alice" / "alice.key", clients / "alice.key")
    alice = Curve.from_files(keys / "server.key", tmp_path / "alice" / "alice.key_secret")
    p = planner(*WINDOWED, "--curve-dir", str(keys), curve=alice)
    try:
        c = p.client(curve=alice)
        seen = c.request("status")["requests"]["status"]
        mallory = Curve.from_files(keys / "server.key", tmp_path / "mallory" / "mallory.key_secret")
        for curve in (mallory, None):            # an unknown key, and no CURVE at all
            with p.client(curve=curve, timeout=0.3, retries=2) as other:
                with pytest.raises(PlannerTimeout):
                    other.request("status")
        assert c.request("status")["requests"]["status"] == seen + 1   # only alice's got in
        # a refused client that asks only once its handshake has failed.  libzmq most
        # often drops the DEALER's pipe then, so a send has no peer (a plain send there
        # blocked for good, once in CI); under load it sometimes keeps the pipe, with
        # no reconnect (5 of 25 runs beside three busy loops).  Either way: a timeout.
        watched = _Watched()
        late = p.client(curve=mallory, timeout=0.3, retries=2, context=watched)
        assert watched.refused(timeout=10.0), "the service did not refuse the handshake"
        got = asked(late, "status", timeout=10.0)
        assert got and isinstance(got[0], PlannerTimeout), got or "the request hung"
        late.close()
        watched.destroy(linger=0)
        c.close()
    finally:
        p.stop()
