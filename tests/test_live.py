"""``--foxglove``: the run live in Foxglove (controller/live.py, docs/recording.md
"Live"), checked with a client that speaks the Foxglove WebSocket protocol
(scripts/foxglove_client.py): it connects, sees the recording's channels advertised,
subscribes, and decodes Grid, PoseInFrame and LaserScan messages."""
from __future__ import annotations

import json
import os
import random
import re
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from conftest import ROOT, read_lines

sys.path.insert(0, str(ROOT / "scripts"))
from foxglove_client import watch  # noqa: E402
from test_record import CHANNELS, T0, TICK, field_msg, frame_msg, grid_cells, map_msg, synthetic_run

from controller.bind import live_bind
from controller.live import LiveServer
from harmonic_mpi import data
from harmonic_mpi.errors import UserError

WANT = ("/map", "/robot/pose", "/sonar")


def test_only_loopback_and_a_port_are_taken():
    assert live_bind("0") == ("127.0.0.1", 0) and live_bind("[::1]:9") == ("::1", 9)
    for bad, why in (("0.0.0.0:8765", "loopback only"), ("10.1.2.3:1", "loopback only"),
                     ("127.0.0.1:x", "expected [HOST:]PORT"), ("70000", "expected [HOST:]PORT")):
        with pytest.raises(UserError, match=re.escape(why)):
            live_bind(bad)


def _serve(server, messages, every=TICK, stop=None):
    """Send ``messages`` to ``server`` one per ``every`` seconds, then frames on until
    ``stop`` is set (each stamped now, as the controller's are)."""
    def run():
        seq = 1000
        for m in messages:
            server.send({**m, "unix": time.time()})
            time.sleep(every)
        while stop is not None and not stop.is_set():
            seq += 1
            server.send(frame_msg(time.time(), seq, [0.5, 3.5, 0.1]))
            time.sleep(every)
    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


def test_a_viewer_sees_the_channels_subscribes_and_decodes():
    server = LiveServer("127.0.0.1:0")
    stop = threading.Event()
    try:
        _serve(server, synthetic_run(40), stop=stop)
        got = watch(server.url, WANT, timeout=20)
    finally:
        stop.set()
        server.close()
    assert {"/map", "/robot/pose", "/sonar", "/tf", "/controller/rule"} <= set(got["channels"])
    assert got["channels"]["/map"]["schemaName"] == "foxglove.Grid"
    assert got["channels"]["/controller/rule"]["encoding"] == "json"
    (_, grid), = got["messages"]["/map"][:1]
    cells = grid_cells(grid)
    assert cells.shape == (30, 40) and set(np.unique(cells)) <= {0, 100}
    _, pose = got["messages"]["/robot/pose"][0]
    assert pose.frame_id == "map" and pose.pose.position.y == pytest.approx(3.5)
    _, scan = got["messages"]["/sonar"][0]
    assert len(scan.ranges) == 16 and scan.frame_id == "robot"


def test_every_channel_but_the_levels_is_advertised_before_anything_is_sent():
    """A viewer may connect the moment the controller says where: no channel is made
    then (a level's field channel comes with its first field)."""
    server = LiveServer("127.0.0.1:0")
    try:
        got = watch(server.url, ["/map"], timeout=1.0)       # nothing sent: it times out
    finally:
        server.close()
    assert set(got["channels"]) == set(CHANNELS) - {"/field/level_0", "/field/level_1"}
    assert got["ended"] == "timeout" and got["messages"]["/map"] == []


def test_a_viewer_that_connects_as_a_level_s_channel_is_made_gets_its_fields():
    """A level's channel is made with its first field (its number comes with it), so
    perhaps while a viewer connects: in 12 such races, at moments spread over the
    connect, each viewer has the channel advertised and gets a field on it."""
    ends = []
    for trial in range(12):
        server = LiveServer("127.0.0.1:0")
        stop, rng = threading.Event(), random.Random(trial)

        def run():
            time.sleep(rng.uniform(0.0, 0.08))
            server.send(map_msg(time.time()))
            for k in range(200):             # a changed field each 20 ms, 4 s at most
                if stop.is_set():
                    break
                server.send(field_msg(time.time(), 0, (15, 20), (0, 0), 2, seed=k))
                time.sleep(0.02)
        t = threading.Thread(target=run, daemon=True)
        t.start()
        try:
            got = watch(server.url, ["/field/level_0"], timeout=5)
        finally:
            stop.set()
            t.join(5)
            server.close()
        ends.append((got["ended"], "/field/level_0" in got["channels"],
                     len(got["messages"]["/field/level_0"])))
    assert all(ended == "want met" and advertised and n >= 1 for ended, advertised, n in ends), ends


def test_a_viewer_that_comes_late_still_gets_the_map():
    """The map is sent once, at the start: a subscription made long after has it sent
    again, stamped now."""
    server = LiveServer("127.0.0.1:0")
    stop = threading.Event()
    try:
        server.send(map_msg(T0))
        _serve(server, [], stop=stop)
        time.sleep(1.0)
        asked = time.time()
        got = watch(server.url, ["/map"], timeout=10)
    finally:
        stop.set()
        server.close()
    assert len(got["messages"]["/map"]) >= 1
    _, grid = got["messages"]["/map"][0]
    assert grid.timestamp.seconds >= int(asked) - 1    # stamped anew, not at T0 (2023)


def test_only_what_a_viewer_subscribes_to_is_converted():
    """With nobody subscribed, every channel is advertised and nothing converted; a
    viewer of the pose alone gets poses converted, the scans and fields still not; a
    level's field is asked of the planner only while its channel (or, for the
    steering level, the descent path) is subscribed, or not advertised yet."""
    server = LiveServer("127.0.0.1:0")
    stop = threading.Event()
    try:
        assert server.wants_field(0, True) and server.wants_field(1, False)   # no channel yet
        for m in synthetic_run(30):
            server.send({**m, "unix": time.time()})
        assert {"/robot/pose", "/sonar", "/field/level_0", "/field/level_1"} <= set(server._channels)
        assert sum(server.counts.values()) == 0
        assert not server.wants_field(0, True) and not server.wants_field(1, False)
        _serve(server, [], stop=stop)
        got = watch(server.url, ["/robot/pose"], want={"/robot/pose": 5}, timeout=20)
    finally:
        stop.set()
        server.close()
    assert len(got["messages"]["/robot/pose"]) >= 5
    assert server.counts["/robot/pose"] >= 5 and server.counts["/sonar"] == 0
    assert server.counts["/field/level_0"] == 0 and server.counts["/tf"] == 0


def test_a_port_in_use_is_one_line():
    server = LiveServer("127.0.0.1:0")
    try:
        port = int(server.url.rsplit(":", 1)[1])
        with pytest.raises(OSError, match=f"cannot serve on 127.0.0.1:{port}"):
            LiveServer(f"127.0.0.1:{port}")
    finally:
        server.close()


def _bridge(*args):
    return subprocess.Popen([sys.executable, "-m", "controller.foxglove_bridge", *args], cwd=ROOT,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_the_bridge_says_where_serves_and_ends_when_its_stdin_closes(tmp_path):
    """spott-foxglove as the controller's child: its first line says where, its
    channels are advertised, and when its stdin closes (the controller gone, however)
    it ends, its last line what it sent."""
    p = _bridge("--stdin", "--controller", f"ipc://{tmp_path}/nobody", "--bind", "127.0.0.1:0")
    try:
        first = p.stdout.readline().strip()
        assert first.startswith("foxglove at ws://127.0.0.1:"), first + p.stderr.read()
        got = watch(first.split(" at ")[1], ["/map"], timeout=1.0)   # no controller: nothing sent
        p.stdin.close()
        assert p.wait(timeout=15) == 0
        said = json.loads(p.stdout.read().strip().splitlines()[-1])
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert set(got["channels"]) == set(CHANNELS) - {"/field/level_0", "/field/level_1"}
    assert said["url"] == first.split(" at ")[1] and said["sent"] == {} and said["failed"] == 0


@pytest.mark.parametrize("args, words", [
    (["--controller", "tcp://127.0.0.1:9", "--bind", "0.0.0.0:0"], "--bind 0.0.0.0:0: loopback only"),
    (["--controller", "nowhere", "--bind", "127.0.0.1:0"], "--controller nowhere: expected tcp://"),
    (["--controller", "tcp://127.0.0.1:9", "--curve-server-key", "k"], "go together"),
])
def test_the_bridge_s_bad_arguments_are_one_line(args, words):
    p = _bridge(*args)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 1 and err == "" and out.strip().splitlines() == [f"error: {out.strip()[7:]}"]
    assert words in out


def test_the_bridge_takes_bad_messages_without_falling(tmp_path, capfd):
    """What comes from a view endpoint is checked: bytes that are not a map, a frame
    with a bad pose or level or time, a map without its shape, lose themselves, each
    kind said once; a good frame still goes."""
    from controller.foxglove_bridge import Bridge
    bridge = Bridge(LiveServer("127.0.0.1:0"), f"ipc://{tmp_path}/nobody", None)
    try:
        for body in (None, "x", [1, 2], {"kind": "frame", "pose": "abc", "command": 5},
                     {"kind": "frame", "pose": [1, 2, "3"], "command": {"level": "x"}, "unix": "now"},
                     {"kind": "map", "unix": 1.0}, {"type": "subscribe_ok", "map": "x"}):
            bridge._take(body)
        assert bridge.pose is None and bridge.level is None
        bridge._take({**frame_msg(time.time(), 1, [0.5, 3.5, 0.1]), "command": {"level": 1}})
        assert bridge.pose == [0.5, 3.5, 0.1] and bridge.level == 1
    finally:
        bridge.close()
    assert bridge.bad == 3 and bridge.failed == 0
    assert bridge.server.skipped["bad frame"] == 2 and bridge.server.skipped["bad map"] == 1
    warned = [line for line in capfd.readouterr().err.splitlines() if "not written" in line]
    assert len(warned) == 2            # once per kind


def test_a_bridge_that_dies_is_said_once_and_the_controller_goes_on(capfd):
    """The controller's side (LiveLink): a bridge killed mid-run is said once on
    stderr, the tick's poll goes on, and the summary gives its exit."""
    import signal

    import zmq

    from controller.live_link import LiveLink
    ctx = zmq.Context()
    link = LiveLink(ctx, "127.0.0.1:0", None)
    try:
        assert link.url.startswith("ws://127.0.0.1:")
        link.proc.send_signal(signal.SIGKILL)
        link.proc.wait(timeout=10)
        for _ in range(3):
            link.poll(dict)
            link.send({"kind": "frame", "unix": time.time()})
    finally:
        link.close()
        ctx.term()
    said = [line for line in capfd.readouterr().err.splitlines() if "bridge exited" in line]
    assert said == [f"spott-controller: --foxglove: the bridge exited {-signal.SIGKILL}; "
                    "the run goes on without it"]
    assert link.summary()["bridge_exit"] == -signal.SIGKILL and link.summary()["sent"] == {}
    assert not os.path.exists(link.dir)


def test_a_port_in_use_stops_the_controller_in_one_line(tmp_path):
    """The bridge's error, as the controller's own one line, before the robot moves."""
    held = LiveServer("127.0.0.1:0")
    port = held.url.rsplit(":", 1)[1]
    key = tmp_path / "radio.key"
    key.write_text(os.urandom(32).hex())
    try:
        r = subprocess.run([sys.executable, "-m", "controller.main", "--planner", "tcp://127.0.0.1:9",
                            "--robot", "127.0.0.1:9", "--map", str(data.path(data.DEMO_FLOOR)),
                            "--goal", "18", "3", "--key-file", str(key), "--foxglove", f"127.0.0.1:{port}"],
                           capture_output=True, text=True, timeout=60, cwd=ROOT)
    finally:
        held.close()
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and len(lines) == 1, r.stderr
    assert lines[0].startswith(f"spott-controller: error: --foxglove 127.0.0.1:{port}: cannot serve on")


@pytest.mark.slow
def test_the_demo_live_in_a_foxglove_client(tmp_path):
    """spott-demo --foxglove: once the controller says where, a client subscribes
    while the robot drives and decodes the map, poses and sonar scans; the run ends
    as ever (reached, no collision)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    p = read_lines(subprocess.Popen([sys.executable, "-m", "controller.demo", "--foxglove", "127.0.0.1:0",
                                     "--goal", "8", "6", "--timeout", "120", "--json", str(tmp_path / "demo.json")],
                                    cwd=ROOT, env=env,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    try:
        end, url, said = time.monotonic() + 120, None, []
        while url is None and time.monotonic() < end:
            line = p.lines.get(timeout=max(0.1, end - time.monotonic()))
            assert line is not None, "".join(said)[-2000:]
            said.append(line)
            m = re.search(r"foxglove at (ws://\S+)", line)
            url = m.group(1) if m else None
        assert url, "".join(said)[-2000:]
        got = watch(url, WANT, want={"/map": 1, "/robot/pose": 20, "/sonar": 20}, timeout=60)
        p.wait(timeout=180)
        while (line := p.lines.get(timeout=5)) is not None:
            said.append(line)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == 0
    summary = json.loads((tmp_path / "demo.json").read_text())
    assert summary["reached"] and summary["collisions"] == 0
    poses = [m.pose.position for _, m in got["messages"]["/robot/pose"]]
    # runs BD (no pose) and BG (no map): a subscription the SDK refused as an unknown
    # channel (scripts/foxglove_client.py now makes it again); say what the watch had
    seen = (got["ended"], got["status"], sorted(got["channels"]),
            {t: len(m) for t, m in got["messages"].items()},
            summary.get("live"), "".join(said)[-3000:])
    assert len(poses) >= 20, seen
    live = summary["live"]                 # the demo's summary says what went to viewers
    assert live["url"] == url and live["failed"] == 0 and live["dropped"] == 0, seen
    assert live["sent"].get("/robot/pose", 0) >= len(poses) and live["sent"].get("/map", 0) >= 1, seen
    assert np.hypot(poses[-1].x - poses[0].x, poses[-1].y - poses[0].y) > 0.05
    assert all(len(m.ranges) == 16 for _, m in got["messages"]["/sonar"])
    assert grid_cells(got["messages"]["/map"][0][1]).shape == (120, 200)
