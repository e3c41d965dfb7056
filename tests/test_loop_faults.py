"""The whole SPOTT loop under faults, with real processes on 127.0.0.1: the radio link
cut while the robot drives (the watchdog must stop it), and floods of bad datagrams
and bad planner requests while it drives (each refused, counted, and the run still
reaches the goal without a collision).

The four processes are started as ``spott-demo --live`` starts them (docs/demo.md):
the robot gets a fixed ``--peer`` (the link's radio address), so the ``status``
requests this test sends straight to the robot are answered to the test and the
robot's telemetry keeps going to the link.
"""
from __future__ import annotations

import json
import os
import re
import select
import socket
import subprocess
import sys
import time

import msgpack
import pytest
import zmq

from controller.launch import free_port, held_port
from harmonic_mpi import data
from harmonic_mpi.radio import Codec, load_key, new_key

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MAP = str(data.path(data.DEMO_FLOOR))
WORLD = str(data.path(data.DEMO_WORLD))
GOAL = (18.0, 3.0)
ROBOT_ID = 2                   # sim_robot.server.ROBOT_ID; the controller is 1
MAX_FRAME = 64 * 1024          # harmonic-planner's default --max-frame
TARGET_STOP_S = 0.5            # the issue: "link cut: the robot stops within 0.5 s"
HOSTILE = {"v": -0.6, "w": 1.0}  # full speed backwards, turning: plain to see if obeyed


# -- the processes --------------------------------------------------------------------

class Loop:
    """planner, radio link, robot and controller, each ``python -m module`` in its own
    session, stdout and stderr to files (nothing can block on a full pipe)."""

    def __init__(self, tmp_path):
        self.dir = tmp_path
        self.key_file = tmp_path / "radio.key"
        self.key_file.write_text(new_key().hex() + "\n")
        self.key_file.chmod(0o600)
        self.key = load_key(self.key_file)
        self.procs: dict[str, subprocess.Popen] = {}

    def _start(self, name, module, *args):
        out = open(self.dir / f"{name}.out", "w")
        err = open(self.dir / f"{name}.err", "w")
        try:
            self.procs[name] = subprocess.Popen(
                [sys.executable, "-m", module, *map(str, args)], cwd=ROOT,
                stdin=subprocess.DEVNULL, stdout=out, stderr=err, start_new_session=True)
        finally:
            out.close()
            err.close()
        return self.procs[name]

    def stderr(self, name) -> str:
        return (self.dir / f"{name}.err").read_text(errors="replace")

    def stdout(self, name) -> str:
        return (self.dir / f"{name}.out").read_text(errors="replace")

    def _wait(self, name, pattern, timeout=30.0):
        proc, end = self.procs[name], time.monotonic() + timeout
        while time.monotonic() < end:
            m = re.search(pattern, self.stderr(name))
            if m:
                return m
            if proc.poll() is not None:
                raise AssertionError(f"{name} exited {proc.returncode}: {self.stderr(name)[-500:]}")
            time.sleep(0.02)
        raise AssertionError(f"no {pattern!r} from {name} within {timeout} s")

    def start(self, world=WORLD, timeout=80, robot_args=()):
        self.planner_ep = f"tcp://127.0.0.1:{free_port()}"
        self._start("planner", "harmonic_mpi.cli.serve", "--map", MAP, "--bind",
                    self.planner_ep, "--radius", "0.25", "--levels", "3", "--solver", "rbgs")
        # the link needs the robot's port before the robot starts (the robot's --peer is
        # the link's radio address): the port is held here while the link starts, and
        # should another process take it before the robot binds it, both start again
        for attempt in range(3):
            with held_port(socket.SOCK_DGRAM) as port:
                self.robot_addr = ("127.0.0.1", port)
                self._start("link", "sim_robot.link", "--listen", "127.0.0.1:0", "--robot",
                            f"127.0.0.1:{port}")
                ready = json.loads(self._wait("link", r'\{"ready".*\}').group(0))["ready"]
            self._start("robot", "sim_robot.server", "--world", world, "--bind",
                        f"127.0.0.1:{port}", "--start", "1.0", "6.0", "0", "--key-file",
                        self.key_file, "--peer", ready["radio"], *robot_args)
            try:
                self._wait("robot", r"listening on")
                break
            except AssertionError:
                if attempt == 2 or "cannot bind" not in self.stderr("robot"):
                    raise
                self.procs["link"].kill()
                self.procs["link"].wait(timeout=10)
        self._wait("planner", r"serving")
        self.json_file = self.dir / "controller.json"
        self._start("controller", "controller.main", "--planner", self.planner_ep, "--robot",
                    ready["listen"], "--map", MAP, "--goal", *GOAL, "--key-file", self.key_file,
                    "--timeout", timeout, "--json", self.json_file)

    def alive(self, name) -> bool:
        return self.procs[name].poll() is None

    def finish_controller(self, timeout) -> tuple[int, dict]:
        proc = self.procs["controller"]
        proc.wait(timeout=timeout)
        lines = self.stdout("controller").strip().splitlines()
        assert lines, f"no summary from the controller: {self.stderr('controller')[-500:]}"
        return proc.returncode, json.loads(lines[-1])

    def kill_all(self):
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.kill()
        for proc in self.procs.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass


@pytest.fixture
def loop(tmp_path):
    lp = Loop(tmp_path)
    yield lp
    lp.kill_all()


class RobotProbe:
    """Signed ``status`` requests straight to the robot's UDP port, with the shared key."""

    def __init__(self, key, addr, sender=3):
        self.codec, self.addr = Codec(key, sender), addr
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)

    def status(self, timeout=0.5):
        """(body, monotonic time of the reply) or (None, None) after ``timeout``."""
        while select.select([self.sock], [], [], 0)[0]:       # a late reply to an earlier ask
            self.sock.recv(65536)
        self.sock.sendto(self.codec.pack("status", {}), self.addr)
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            if not select.select([self.sock], [], [], left)[0]:
                break
            data = self.sock.recv(65536)
            now = time.monotonic()
            pkt = self.codec.try_unpack(data)
            if pkt is not None and pkt.kind == "status" and pkt.sender == ROBOT_ID:
                return pkt.body, now
        return None, None

    def status_now(self) -> dict:
        for _ in range(5):
            body, _ = self.status()
            if body is not None:
                return body
        raise AssertionError("the robot does not answer status requests")

    def close(self):
        self.sock.close()


def _wait_moving(probe, loop, min_v=0.2, timeout=40.0) -> dict:
    """Poll the robot (every 50 ms, at most ``timeout`` s) until it drives at > min_v."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for name in ("planner", "robot", "link", "controller"):
            assert loop.alive(name), f"{name} died: {loop.stderr(name)[-500:]}"
        body, _ = probe.status()
        if body is not None and body["v"] > min_v:
            return body
        time.sleep(0.05)
    raise AssertionError(f"the robot was not moving at > {min_v} m/s within {timeout} s")


# -- 1. link cut --------------------------------------------------------------------------

@pytest.mark.exclusive
@pytest.mark.slow
def test_link_cut_the_watchdog_stops_the_robot(loop, record_property):
    """SIGKILL the radio link while the robot drives: no command reaches it any more,
    and its watchdog (the product as shipped: 0.25 s, then an emergency stop at the
    braking limit, docs/robot.md) must bring it to rest within 0.5 s of the cut.

    Measured from the kill by polling the robot's own status: the first reply with
    ``stopped_by_watchdog`` (braking begins) and the first with v = w = 0 (at rest)."""
    loop.start(timeout=60)
    probe = RobotProbe(loop.key, loop.robot_addr)
    try:
        before = _wait_moving(probe, loop, min_v=0.4)     # near its 0.5 m/s cruise
        assert before["watchdog_stops"] == 0 and not before["stopped_by_watchdog"]
        link = loop.procs["link"]
        link.kill()
        cut = time.monotonic()
        link.wait(timeout=10)
        samples = []                       # (seconds after the cut, status body)
        end = cut + 5.0
        for _ in range(600):               # bounded: at most 600 asks and 5 s
            if time.monotonic() > end:
                break
            body, at = probe.status(timeout=0.2)
            if body is not None:
                samples.append((at - cut, body))
                if len([1 for _, b in samples if b["v"] == 0.0 and b["w"] == 0.0]) >= 10:
                    break                  # ten still samples in a row or more: stopped
            time.sleep(0.01)
        assert loop.alive("robot") and loop.alive("planner")
    finally:
        probe.close()

    assert samples, "no status reply after the cut"
    braking = next((t for t, b in samples if b["stopped_by_watchdog"]), None)
    stopped = next((i for i, (_, b) in enumerate(samples) if b["v"] == 0.0 and b["w"] == 0.0),
                   None)
    v_cut = samples[0][1]["v"]
    v_brake = max(b["v"] for _, b in samples)      # it may accelerate until the watchdog
    print(f"\nlink cut at v={v_cut:.3f} m/s, braking from {v_brake:.3f} m/s: watchdog braking seen {braking} s after the cut, "
          f"stopped (v = w = 0) {samples[stopped][0] if stopped is not None else None} s after, "
          f"{len(samples)} status replies")
    assert braking is not None, "the watchdog never fired after the link was cut"
    assert stopped is not None, f"the robot did not stop: last {samples[-1][1]}"
    t_stop = samples[stopped][0]
    record_property("link_cut_v_mps", v_cut)
    record_property("braking_from_v_mps", v_brake)
    record_property("watchdog_braking_after_cut_s", round(braking, 3))
    record_property("stopped_after_cut_s", round(t_stop, 3))
    last = samples[-1][1]
    # the watchdog, and nothing else, stopped it: it fired once, no command came since
    assert last["watchdog_stops"] == 1 and last["stopped_by_watchdog"], last
    assert last["commands"] == samples[0][1]["commands"], "a command arrived after the cut"
    # it braked: from the watchdog on, the speed never rose again, and once still it stays
    after = [b["v"] for _, b in samples if b["stopped_by_watchdog"]]
    assert all(b <= a for a, b in zip(after, after[1:])), after
    still = [b for _, b in samples[stopped:]]
    assert all(b["v"] == 0.0 and b["w"] == 0.0 for b in still)
    assert all(b["true_pose"] == still[0]["true_pose"] for b in still), "moving while stopped"
    assert last["collisions"] == 0 and not last["bumper"]
    assert t_stop <= TARGET_STOP_S, (f"at rest {t_stop:.2f} s after the link cut (target "
                                     f"{TARGET_STOP_S} s); the watchdog fired {braking:.2f} s "
                                     f"after it, braking from {v_brake:.2f} m/s")


# -- 2. floods ----------------------------------------------------------------------------

def _paced(items, send, *, burst=16, gap=0.01, limit_s=5.0) -> int:
    """Send each of ``items`` (a finite list: bounded count) in bursts of ``burst``
    with ``gap`` s between bursts (about 1600 a second: the robot reads 64 a tick,
    3200 a second, so its socket buffer never overflows), for ``limit_s`` s at most."""
    end, sent = time.monotonic() + limit_s, 0
    for item in items:
        if time.monotonic() > end:
            break
        send(item)
        sent += 1
        if sent % burst == 0:
            time.sleep(gap)
    return sent


def _robot_flood(key, addr) -> dict:
    """Bad datagrams to the robot, by the codec reason each one must be refused as;
    every forged one would drive the robot backwards if it were obeyed."""
    n = 200
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sent = {}
    try:
        def send(data):
            sock.sendto(data, addr)

        good = Codec(key, 9).pack("cmd", HOSTILE)
        malformed = [b"\xc1" * (1 + i % 40) if i % 3 == 0 else             # never msgpack
                     b"not msgpack %d" % i if i % 3 == 1 else               # trailing data
                     good[:-1 - i % 20]                                     # cut short
                     for i in range(n)]
        sent["malformed"] = _paced(malformed, send)
        unsigned = [msgpack.packb([1, "cmd", 5, i + 1, time.time(), HOSTILE]) if i % 2 else
                    msgpack.packb([1, "cmd", 5, i + 1, time.time(), HOSTILE, None])
                    for i in range(n)]
        sent["unsigned"] = _paced(unsigned, send)
        wrong_key = Codec(new_key(), 5)
        sent["bad-signature"] = _paced([wrong_key.pack("cmd", HOSTILE) for _ in range(n)], send)
        old_clock = Codec(key, 6, clock=lambda: time.time() - 30.0)
        sent["stale"] = _paced([old_clock.pack("cmd", HOSTILE) for _ in range(n)], send)
        sent["oversized"] = _paced([b"\x97" + b"\x00" * 1500] * (n // 4), send)
        sent["version"] = _paced([msgpack.packb([2, "cmd", 5, i + 1, time.time(), HOSTILE,
                                                 b"\x00" * 16]) for i in range(n // 4)], send)
        # replayed: (a) a signed status sent again, in 8 rounds of 1 fresh + 24 copies
        # (fresh each round, so no copy is near the 1 s age limit); (b) old sequence
        # numbers, below the window of 64; (c) datagrams claiming the robot's own id
        replayed, fresh = 0, 0
        again = Codec(key, 7)
        for _ in range(8):
            data = again.pack("status", {})
            send(data)                     # accepted: a status reply comes back
            fresh += 1
            replayed += _paced([data] * 24, send)
        old = Codec(key, 8)
        seqs = [old.pack("status", {}) for _ in range(100)]
        send(seqs[-1])                     # seq 100 accepted; 1..30 are below 100 - 64
        fresh += 1
        time.sleep(0.05)
        replayed += _paced(seqs[:30], send)
        replayed += _paced([Codec(key, ROBOT_ID).pack("cmd", HOSTILE) for _ in range(50)], send)
        sent["replayed"] = replayed
        sent["_fresh"] = fresh
    finally:
        sock.close()
    return sent


def _planner_flood(endpoint) -> tuple[dict, dict]:
    """Bad requests to the planner's ROUTER from a DEALER, by the error reason each
    must get; (sent, error replies received by reason)."""
    n = 200
    pk = msgpack.packb
    kinds = {
        "not_msgpack": [[b"\xc1" + b"%d" % i] for i in range(n)],
        "wrong_type": [[pk({"v": 1, "type": "set_goal", "id": i, "x": "left", "y": 3.0})]
                       for i in range(n)],
        "unknown_type": [[pk({"v": 1, "type": "teleport", "id": i})] for i in range(n)],
        "bad_version": [[pk({"v": 2, "type": "status", "id": i})] for i in range(n)],
        "outside_map": [[pk({"v": 1, "type": "set_goal", "id": i, "x": 1000.0 + i, "y": -50.0})]
                        for i in range(n)],
        "too_large": [[b"\x00" * (MAX_FRAME + 1000)] for _ in range(20)],
        "bad_frame": [[b"x", pk({"v": 1, "type": "status", "id": i})] if i % 2 else
                      [b"a", b"b", pk({"v": 1, "type": "status", "id": i})] for i in range(n)],
    }
    ctx = zmq.Context()
    sock = ctx.socket(zmq.DEALER)
    sock.linger = 0
    sock.connect(endpoint)
    sent, got = {}, {}
    try:
        def drain(wait_ms):
            while sock.poll(wait_ms):
                reply = msgpack.unpackb(sock.recv_multipart()[-1], raw=False)
                key = reply.get("reason") if reply.get("type") == "error" else reply.get("type")
                got[key] = got.get(key, 0) + 1
                wait_ms = 0

        for reason, frames in kinds.items():
            end, sent[reason] = time.monotonic() + 10.0, 0
            for i in range(0, len(frames), 20):          # bounded: the list, and 10 s
                if time.monotonic() > end:
                    break
                for f in frames[i:i + 20]:
                    sock.send_multipart(f)
                    sent[reason] += 1
                deadline = time.monotonic() + 2.0
                while (sum(got.values()) < sum(sent.values()) and time.monotonic() < deadline):
                    drain(50)
        drain(200)
    finally:
        sock.close(linger=0)
        ctx.term()
    return sent, got


def _planner_status(endpoint) -> dict:
    ctx = zmq.Context()
    sock = ctx.socket(zmq.DEALER)
    sock.linger = 0
    sock.connect(endpoint)
    try:
        for attempt in range(5):
            sock.send(msgpack.packb({"v": 1, "type": "status", "id": 10_000 + attempt}))
            end = time.monotonic() + 2.0
            while sock.poll(max(1, int((end - time.monotonic()) * 1000))):
                reply = msgpack.unpackb(sock.recv(), raw=False)
                if reply.get("type") == "status_ok":
                    return reply
        raise AssertionError("the planner does not answer status")
    finally:
        sock.close(linger=0)
        ctx.term()


@pytest.mark.slow
def test_floods_are_refused_counted_and_the_run_completes(loop, record_property):
    """While the robot drives to the goal: bad datagrams straight to the robot's port
    and bad requests to the planner's ROUTER.  Each is refused and counted by its
    reason, both processes live on, and the run reaches the goal with no collision."""
    loop.start(timeout=80)
    probe = RobotProbe(loop.key, loop.robot_addr)
    try:
        _wait_moving(probe, loop)
        robot0 = probe.status_now()
        planner0 = _planner_status(loop.planner_ep)

        t0 = time.monotonic()
        robot_sent = _robot_flood(loop.key, loop.robot_addr)
        planner_sent, replies = _planner_flood(loop.planner_ep)
        flood_s = time.monotonic() - t0
        time.sleep(0.3)                    # let the robot read the last of its queue
        for name in ("planner", "robot", "controller"):
            assert loop.alive(name), f"{name} died in the flood: {loop.stderr(name)[-500:]}"
        robot1 = probe.status_now()
        planner1 = _planner_status(loop.planner_ep)
    finally:
        probe.close()

    fresh = robot_sent.pop("_fresh")
    codec = {k: robot1["codec"][k] - robot0["codec"].get(k, 0) for k in robot1["codec"]}
    errors = {k: planner1["errors"].get(k, 0) - planner0["errors"].get(k, 0)
              for k in set(planner1["errors"]) | set(planner_sent)}
    print(f"\nflood took {flood_s:.1f} s\nrobot: sent {robot_sent}, codec counted {codec}"
          f"\nplanner: sent {planner_sent}, error replies {replies}, status counted {errors}")
    record_property("robot_flood", json.dumps({"sent": robot_sent, "counted": codec}))
    record_property("planner_flood", json.dumps({"sent": planner_sent, "counted": errors}))
    assert robot_sent == {"malformed": 200, "unsigned": 200, "bad-signature": 200, "stale": 200,
                          "oversized": 50, "version": 50, "replayed": 8 * 24 + 30 + 50}
    for reason, n in robot_sent.items():
        assert codec[reason] >= n, (reason, codec[reason], n)
    # the floods' few good datagrams (and the controller's) were accepted; a refused
    # datagram changes nothing, so no body check saw one either
    assert codec["accepted"] >= fresh
    assert robot1["dropped"] == robot0["dropped"], (robot0["dropped"], robot1["dropped"])
    # the controller's commands still got through the flood: the watchdog never fired
    assert robot1["commands"] > robot0["commands"]
    assert robot1["watchdog_stops"] == robot0["watchdog_stops"], robot1
    assert planner_sent == {"not_msgpack": 200, "wrong_type": 200, "unknown_type": 200,
                            "bad_version": 200, "outside_map": 200, "too_large": 20,
                            "bad_frame": 200}
    for reason, n in planner_sent.items():
        assert replies.get(reason, 0) == n, (reason, replies)      # TCP: every reply comes
        assert errors[reason] >= n, (reason, errors[reason], n)
    assert planner1["goal"] is not None and planner1["goal"]["x"] == GOAL[0], planner1["goal"]

    rc, s = loop.finish_controller(timeout=100)
    assert rc == 0 and s["reached"] and s["collisions"] == 0, s
    full = json.loads(loop.json_file.read_text())
    x, y = full["trajectory"][-1][1:3]
    assert abs(x - GOAL[0]) < 0.35 and abs(y - GOAL[1]) < 0.35
    for name in ("planner", "robot"):
        assert loop.alive(name), f"{name} died: {loop.stderr(name)[-500:]}"
    final = RobotProbe(loop.key, loop.robot_addr, sender=10)
    try:
        last = final.status_now()
    finally:
        final.close()
    assert last["collisions"] == 0
