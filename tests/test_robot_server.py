"""``sim-robot`` as a real subprocess on 127.0.0.1, driven with signed datagrams."""
import json
import math
import os
import select
import signal
import socket
import subprocess
import sys
import time

import msgpack
import pytest

from harmonic_mpi.radio import Codec, new_key
from tests.conftest import OFFICE

START = (0.5, 3.2, 0.0)        # in the office corridor at 0.1 m per cell, facing +x
CONTROLLER = 1


def robot_cmd(*args, key_file=None):
    cmd = [sys.executable, "-m", "sim_robot.server", "--world", str(OFFICE), "--resolution", "0.1",
           "--bind", "127.0.0.1:0", "--start", *map(str, START)]
    return cmd + (["--key-file", str(key_file)] if key_file else []) + list(args)


class Robot:
    """The subprocess and a controller-side socket and codec talking to it."""

    def __init__(self, proc, port, key, ready=""):
        self.proc, self.addr, self.key, self.ready = proc, ("127.0.0.1", port), key, ready
        self.codec = Codec(key, CONTROLLER)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))

    def send(self, kind, body):
        data = self.codec.pack(kind, body)
        self.sock.sendto(data, self.addr)
        return data

    def raw(self, data):
        self.sock.sendto(data, self.addr)

    def packets(self, seconds, kind=None):
        """Every accepted packet (of ``kind``) arriving within ``seconds``."""
        out, end = [], time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            if not select.select([self.sock], [], [], left)[0]:
                break
            pkt = self.codec.try_unpack(self.sock.recv(65536))
            if pkt is not None and (kind is None or pkt.kind == kind):
                out.append(pkt)
        return out

    def status(self):
        self.send("status", {})
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            for pkt in self.packets(0.5, "status"):
                return pkt.body
        raise AssertionError("no status reply within 3 s")

    def drive(self, v, w, seconds, every=0.1):
        """Send cmd every ``every`` s for ``seconds`` (bounded count); the telemetry meanwhile."""
        got = []
        for _ in range(int(round(seconds / every))):
            self.send("cmd", {"v": v, "w": w})
            got += self.packets(every, "telemetry")
        return got


def start(tmp_path, *args, key=None):
    key = key or new_key()
    key_file = tmp_path / "radio.key"
    key_file.write_text(key.hex() + "\n")
    proc = subprocess.Popen(robot_cmd(*args, key_file=key_file), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    ready = select.select([proc.stderr], [], [], 15.0)[0]
    line = proc.stderr.readline() if ready else ""
    if "listening on" not in line:
        proc.kill()
        raise AssertionError(f"sim-robot did not start: {line!r} {proc.stderr.read()!r}")
    return Robot(proc, int(line.rsplit(":", 1)[1]), key, line.strip())


def stop(r):
    r.sock.close()
    if r.proc.poll() is None:
        r.proc.kill()
    r.proc.communicate(timeout=10)


@pytest.fixture
def robot(tmp_path):
    r = start(tmp_path)
    try:
        yield r
    finally:
        stop(r)


def test_commands_move_the_robot_in_the_commanded_direction(robot):
    tel = robot.drive(0.3, 0.0, 1.5)
    assert tel, "no telemetry while driving"
    x, y, theta = tel[-1].body["pose"]
    assert x - START[0] > 0.15 and abs(y - START[1]) < 0.01 and theta == 0.0
    assert tel[-1].body["v"] > 0 and tel[-1].body["last_cmd"] > 0
    assert len(tel[-1].body["sonar"]) == 16
    tel = robot.drive(0.0, 0.5, 1.5)        # turn on the spot, counter-clockwise
    x2, y2, theta2 = tel[-1].body["pose"]
    assert theta2 > 0.3 and abs(x2 - x) < 0.1
    st = robot.status()
    assert st["commands"] == 30 and st["collisions"] == 0


def test_telemetry_arrives_at_about_ten_hertz(robot):
    robot.send("status", {})                 # any valid packet makes us the telemetry peer
    robot.packets(0.3)
    tel = robot.packets(2.0, "telemetry")
    assert 12 <= len(tel) <= 28
    ts = [p.body["t"] for p in tel]
    assert ts == sorted(ts)
    assert all(len(p.body["sonar"]) == 16 and p.body["last_cmd"] == 0 for p in tel)


def test_watchdog_stops_the_robot_within_half_a_second_of_the_last_command(robot):
    for _ in range(40):                      # bounded: up to 4 s to reach full speed
        tel = robot.drive(0.3, 0.0, 0.1)
        if tel and tel[-1].body["v"] == pytest.approx(0.3):
            break
    assert tel and tel[-1].body["v"] == pytest.approx(0.3) and not tel[-1].body["stopped_by_watchdog"]
    # The time runs from the moment the last command leaves; status requests every 20 ms
    # (cheap for the robot, unlike telemetry with its sonar) see the stop when it happens.
    robot.send("cmd", {"v": 0.3, "w": 0.0})
    last_cmd = time.monotonic()
    stopped = None
    for _ in range(150):                     # bounded: at most 150 x 20 ms
        robot.send("status", {})
        for pkt in robot.packets(0.02, "status"):
            if pkt.body["v"] == 0.0 and stopped is None:
                stopped = time.monotonic(), pkt.body
        if stopped is not None:
            break
    assert stopped is not None, "the robot did not stop within 3 s of the last command"
    at, st = stopped
    assert st["stopped_by_watchdog"] and st["watchdog_stops"] == 1
    # 0.25 s watchdog + one 20 ms step + 0.12 s of emergency braking from 0.3 m/s
    # (Limits.brake): inside the 0.5 s target, which braking at the acceleration limit
    # alone (0.6 s after the watchdog) would miss
    assert at - last_cmd < 0.5


def test_bind_port_zero_prints_the_port_it_bound(tmp_path):
    r = start(tmp_path)                      # robot_cmd binds 127.0.0.1:0
    try:
        assert r.ready == f"sim-robot: listening on 127.0.0.1:{r.addr[1]}"
        assert r.addr[1] > 0
        r.send("status", {})
        assert select.select([r.sock], [], [], 5.0)[0], "no reply from the printed port"
        data, source = r.sock.recvfrom(65536)
        assert source == r.addr and r.codec.unpack(data).kind == "status"
    finally:
        stop(r)


def test_bad_datagrams_are_counted_and_never_move_the_robot(robot):
    go = {"v": 0.6, "w": 1.0}
    stamp = time.time()
    unsigned = msgpack.packb([1, "cmd", CONTROLLER, 1, stamp, go])
    forged = Codec(new_key(), CONTROLLER).pack("cmd", go)
    stale = Codec(robot.key, 7, clock=lambda: time.time() - 10).pack("cmd", go)
    valid = robot.codec.pack("cmd", {"v": 0.0, "w": 0.0})
    bad = [unsigned, forged, stale, b"", b"\xc1garbage", valid[:-5], valid + b"x",
           bytes(2000), valid]
    for data in bad:
        robot.raw(data)
    for _ in range(3):
        robot.raw(valid)                     # replays of the one accepted datagram
    for body in ({"v": "fast", "w": 0.0}, {"v": math.nan, "w": 0.0}, {"v": 0.6},
                 {"v": True, "w": 0.0}, {"v": 0.6, "w": 0.0, "extra": 1}):
        robot.send("cmd", body)
    robot.send("launch", {})
    robot.send("status", {"please": 1})
    time.sleep(0.5)
    st = robot.status()
    codec = st["codec"]
    assert codec["unsigned"] == 1 and codec["bad-signature"] == 1 and codec["stale"] == 1
    assert codec["malformed"] == 4 and codec["oversized"] == 1 and codec["replayed"] == 3
    assert st["dropped"]["bad-body"] == 6 and st["dropped"]["unknown-kind"] == 1
    assert st["commands"] == 1 and st["last_cmd"] > 0      # only the valid stop command
    assert st["true_pose"] == list(START) and st["v"] == 0.0 and st["w"] == 0.0


def test_sigterm_exits_zero_with_one_json_line(robot):
    robot.drive(0.2, 0.0, 0.5)
    robot.proc.send_signal(signal.SIGTERM)
    out, err = robot.proc.communicate(timeout=10)
    assert robot.proc.returncode == 0, err
    lines = out.strip().splitlines()
    assert len(lines) == 1
    final = json.loads(lines[0])
    assert final["exit"] == "SIGTERM" and final["commands"] == 5
    assert final["pose"][0] > START[0] and "codec" in final and final["t"] > 0


def test_duration_ends_the_run(tmp_path):
    r = start(tmp_path, "--duration", "0.5", "--peer", "127.0.0.1:9")
    try:
        out, err = r.proc.communicate(timeout=15)
    finally:
        r.sock.close()
        if r.proc.poll() is None:
            r.proc.kill()
    assert r.proc.returncode == 0, err
    final = json.loads(out)
    assert final["exit"] == "duration" and final["t"] == pytest.approx(0.5, abs=0.03)
    assert final["telemetry_sent"] >= 4      # to the fixed --peer


@pytest.mark.parametrize("content, args, message", [
    ("not hex at all", [], "64 hex digits"),
    (None, [], "no radio key"),
    ("ab" * 32, ["--start", "0.05", "3.2", "0"], "overlaps"),
    ("ab" * 32, ["--rate", "0"], "--rate"),
    ("ab" * 32, ["--seed", "-3"], "--seed"),
    ("ab" * 32, ["--bind", "localhost"], "HOST:PORT"),
    ("ab" * 32, ["--resolution", "nan"], "--resolution"),
    ("ab" * 32, ["--world", "/nonexistent/x.map"], "not found"),
    ("ab" * 32, ["--speed", "9"], "unrecognized"),
])
def test_bad_input_is_one_line_and_exit_1(tmp_path, content, args, message):
    cmd = robot_cmd()
    if content is not None:
        (tmp_path / "k").write_text(content)
        cmd += ["--key-file", str(tmp_path / "k")]
    env = {k: v for k, v in os.environ.items() if k != "SPOTT_RADIO_KEY"}
    p = subprocess.run(cmd + args, capture_output=True, text=True, timeout=30, env=env)
    assert p.returncode == 1 and p.stdout == ""
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and lines[0].startswith("sim-robot: error:")
