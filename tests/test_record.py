"""The recorder (spott-controller --record: MCAP in Foxglove's schemas) and spott-replay:
a synthetic run of every message kind written and read back, spott-replay's errors
and its GIF (the demo recorded end to end: test_record_demo.py)."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from controller import frames, replay
from controller.record import Recorder, unix_ns
from harmonic_mpi.service.protocol import LOG_V_FLOOR, pack_bits, pack_field

ROOT = Path(__file__).resolve().parents[1]
T0 = 1_700_000_000.0
TICK = 0.125                    # s: exact in binary, so that the 1 Hz trajectory is exact
BEARINGS = [math.radians(22.5 * i) for i in range(16)]
MOUNT = 0.23
CHANNELS = {"/map": "foxglove.Grid", "/sonar_map": "foxglove.Grid",
            "/field/level_0": "foxglove.Grid", "/field/level_1": "foxglove.Grid",
            "/robot/pose": "foxglove.PoseInFrame", "/tf": "foxglove.FrameTransform",
            "/paths/trajectory": "foxglove.PosesInFrame", "/paths/descent": "foxglove.PosesInFrame",
            "/sonar": "foxglove.LaserScan", "/controller/rule": "spott.Rule",
            "/planner/status": "spott.PlannerStatus"}
DEMO_CHANNELS = set(CHANNELS) - {"/field/level_1"}      # the levels a run has vary


# -- a synthetic run ----------------------------------------------------------------------

def _blocked(h, w):
    b = np.zeros((h, w), dtype=bool)
    b[0, :] = b[-1, :] = b[:, 0] = b[:, -1] = True
    b[2:5, 3:6] = True                  # a block near the top-left: a wrong row order shows
    return b


def map_msg(unix, h=30, w=40, res=0.1, origin=(-1.0, 2.0)):
    return {"kind": "map", "unix": unix, "shape": [h, w], "resolution": res,
            "origin": list(origin), "blocked": pack_bits(_blocked(h, w))}


def field_msg(unix, level, shape, origin, factor, res_map=0.1, seed=0):
    rng = np.random.default_rng(seed)
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    log_v = -0.3 * np.hypot(yy - h / 2, xx - w / 2) * (1 + 1e-3 * rng.random((h, w)))
    blocked = np.zeros((h, w), dtype=bool)
    blocked[0, :] = True
    log_v[blocked] = -np.inf
    return {"kind": "field", "unix": unix, "level": level, "origin": list(origin), "factor": factor,
            "resolution": res_map * factor, "converged": False, "map_version": 1,
            **pack_field(log_v, blocked)}


def sonar_map_msg(unix, h=30, w=40, k=1):
    q = np.zeros((h, w), dtype=np.int8)
    q[10:12, 20:20 + 4 * k] = 100
    q[1, 1] = -50
    return {"kind": "sonar_map", "unix": unix, "t": 0.0, "shape": [h, w], "resolution": 0.1,
            "origin": [-1.0, 2.0], "scale": frames.LOGODDS_SCALE, "logodds": q.tobytes(),
            "found": pack_bits(q > 60), "updates": k}


def frame_msg(unix, seq, pose):
    sonar = None if pose is None else [1.0 + 0.1 * i for i in range(16)]
    return {"kind": "frame", "unix": unix, "seq": seq, "t": round(seq * TICK, 3),
            "tele_unix": unix, "robot_t": None, "pose": pose, "v": 0.3, "w": 0.0, "robot_v": 0.3,
            "sonar": sonar, "bearings": BEARINGS, "echoes": [i == 3 for i in range(16)],
            "mount_radius": MOUNT, "radius": MOUNT, "rule": "follow" if seq else "wait",
            "action": "steer", "state": {"front_range": 1.0, "heading_error": None},
            "command": {"direction": [1.0, 0.0], "level": 0, "focus": None, "converged": False,
                        "goal": [2.5, 3.5], "age": 0.1},
            "goal": [2.5, 3.5], "obstacles": [], "collisions": 0, "distance_m": 0.03 * seq,
            "link": {"telemetry_accepted": seq, "telemetry_rejected": 0, "commands": seq,
                     "send_errors": 0, "planner_up": True, "planner_resends": 0,
                     "planner_reconnects": 0}}


def synthetic_run(n_frames=40) -> list:
    """The messages of a short run in the order the controller sends them: the map, then
    per tick a frame and what else arrived (sonar map, planner status, fields, paths).
    The first frame has no pose (no telemetry yet); the same field comes twice."""
    out = [map_msg(T0)]
    for k in range(n_frames):
        u = T0 + TICK * (k + 1)
        out.append(frame_msg(u, k, None if k == 0 else [-0.5 + 0.05 * k, 3.5, 0.1 * k]))
        if k in (10, 20):
            out.append(sonar_map_msg(u, k=k // 10))
        if k % 2 == 1:
            out.append({"kind": "planner", "unix": u, "status": {"sweeps": k, "levels": [1, 2]}})
        if k in (5, 15, 25):
            out.append(field_msg(u, 0, (30, 40), (0, 0), 1, seed=k))
            out.append({"kind": "path", "unix": u, "level": 0, "from": [0.0, 3.5],
                        "points": [[0.0, 3.5], [0.5, 3.5], [1.0, 3.6]]})
        if k in (8, 9):                 # a coarse window, twice the same: written once
            out.append(field_msg(u, 1, (6, 8), (4, 2), 2, seed=1))
    return out


def read_back(path):
    """{topic: [(log_time, schema name, decoded message)]} in file order, and the
    topics' message encodings."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
    out, enc = {}, {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            enc[channel.topic] = channel.message_encoding
            if channel.message_encoding == "json":
                m = json.loads(message.data)
            else:
                m = DecoderFactory().decoder_for(channel.message_encoding, schema)(message.data)
            out.setdefault(channel.topic, []).append((message.log_time, schema.name, m))
    return out, enc


def grid_cells(g) -> np.ndarray:
    """A decoded Grid's cells as a top-down array (our maps' row order)."""
    dtype = {1: np.uint8, 7: "<f4"}[g.fields[0].type]
    a = np.frombuffer(g.data, dtype=dtype).reshape(-1, g.column_count)
    return a[::-1]


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    msgs = synthetic_run()
    rec = Recorder(path)
    for m in msgs:
        rec.send(m)
    rec.close()
    return path, msgs, rec


# -- the recorder -------------------------------------------------------------------------

def test_in_a_thread_the_recording_is_the_same(recording, tmp_path):
    from controller.record import InThread
    path, msgs, _ = recording
    queued = InThread(Recorder(tmp_path / "q.mcap"))
    for m in msgs:
        queued.send(m)                   # returns at once; the thread writes
    queued.close()
    a, _ = read_back(path)
    b, _ = read_back(tmp_path / "q.mcap")
    assert queued.dropped == 0
    assert {t: [(m[0], m[1]) for m in v] for t, v in a.items()} == \
        {t: [(m[0], m[1]) for m in v] for t, v in b.items()}


def test_in_a_thread_a_sink_error_loses_one_message_and_is_said_once(capfd):
    """An error the SDK raises in a sink's send (a live server's, say) must not end
    the writer's thread: every later message would go nowhere, and nothing would say."""
    from controller.record import InThread

    class Flaky:
        def __init__(self):
            self.got = []

        def send(self, msg):
            if msg["n"] in (1, 2):
                raise RuntimeError("the server refused it")
            self.got.append(msg["n"])

        def flush(self):
            pass

        def close(self):
            pass
    queued = InThread(Flaky())
    for n in range(5):
        queued.send({"kind": "frame", "n": n})
    queued.close()
    assert queued.sink.got == [0, 3, 4] and queued.failed == 2 and queued.dropped == 0
    err = capfd.readouterr().err.splitlines()
    assert err[0] == "spott-controller: Flaky: a frame message not sent (RuntimeError: the server refused it)"
    assert err[1:] == ["spott-controller: Flaky: 0 messages dropped (the writer fell behind), 2 failed"]


def test_every_channel_its_schema_and_counts(recording):
    path, msgs, rec = recording
    got, enc = read_back(path)
    assert {t: v[0][1] for t, v in got.items()} == CHANNELS
    assert enc["/controller/rule"] == enc["/planner/status"] == "json"
    assert all(enc[t] == "protobuf" for t in CHANNELS if not t.startswith(("/controller", "/planner")))
    n = {t: len(v) for t, v in got.items()}
    frames_ = [m for m in msgs if m["kind"] == "frame"]
    posed = [m for m in frames_ if m["pose"] is not None]
    assert n["/controller/rule"] == len(frames_)            # every tick, with or without a pose
    assert n["/robot/pose"] == n["/tf"] == n["/sonar"] == len(posed) == len(frames_) - 1
    assert n["/map"] == 1 and n["/sonar_map"] == 2 and n["/planner/status"] == 20
    assert n["/field/level_0"] == 3 and n["/paths/descent"] == 3
    assert n["/field/level_1"] == 1                         # the repeat is left out
    assert rec.counts == n


def test_log_times_are_the_messages_unix_times(recording):
    path, msgs, _ = recording
    got, _ = read_back(path)
    times = sorted(t for v in got.values() for t, _, _ in v)
    in_file = _file_order(path)
    assert in_file == sorted(in_file) and len(in_file) == len(times)    # written in time order
    sent = {unix_ns(m["unix"]) for m in msgs}
    assert set(times) <= sent
    posed = [m for m in msgs if m["kind"] == "frame" and m["pose"] is not None]
    assert [t for t, _, _ in got["/robot/pose"]] == [unix_ns(m["unix"]) for m in posed]
    for topic, items in got.items():
        for t, _, m in items:
            if topic.startswith(("/controller", "/planner")):
                continue
            stamp = m.timestamp.seconds * 1_000_000_000 + m.timestamp.nanos
            assert stamp == t, topic                         # one clock: stamp = log time


def _file_order(path):
    from mcap.reader import NonSeekingReader
    with open(path, "rb") as f:
        return [m.log_time for _, _, m in NonSeekingReader(f).iter_messages()]


def test_the_map_grid_cells_rows_flipped_and_placed(recording):
    path, msgs, _ = recording
    got, _ = read_back(path)
    g = got["/map"][0][2]
    m = msgs[0]
    assert grid_cells(g).tolist() == (_blocked(30, 40).astype(np.uint8) * 100).tolist()
    assert (g.pose.position.x, g.pose.position.y) == (-1.0, 2.0)       # the bottom-left corner
    assert g.cell_size.x == g.cell_size.y == m["resolution"] and g.frame_id == "map"
    assert g.column_count == 40 and len(g.data) == 30 * 40
    # Foxglove's first row is the bottom one: the block near the top is in the last rows
    a = np.frombuffer(g.data, dtype=np.uint8).reshape(30, 40)
    assert a[-4, 4] == 100 and a[3, 4] == 0


def test_the_field_and_sonar_map_grids(recording):
    path, msgs, _ = recording
    got, _ = read_back(path)
    f1 = [m for m in msgs if m["kind"] == "field" and m["level"] == 1][0]
    g = got["/field/level_1"][0][2]
    expect = np.frombuffer(f1["log_v"], dtype="<f4").reshape(6, 8)
    assert np.array_equal(grid_cells(g), expect)
    assert grid_cells(g)[0, 0] == np.float32(LOG_V_FLOOR)    # -inf as -3e38, top row blocked
    # its top-left map cell is (col 4, row 2), 2 map cells a field cell, 6 rows: the
    # bottom-left corner is at map row 2 + 12 from the top of a 30-row map
    assert g.pose.position.x == pytest.approx(-1.0 + 4 * 0.1)
    assert g.pose.position.y == pytest.approx(2.0 + (30 - (2 + 6 * 2)) * 0.1)
    assert g.cell_size.x == pytest.approx(0.2)
    s = got["/sonar_map"][1][2]
    sm = [m for m in msgs if m["kind"] == "sonar_map"][1]
    assert np.allclose(grid_cells(s), frames.unpack_logodds(sm))
    assert (s.pose.position.x, s.pose.position.y) == (-1.0, 2.0)


def test_pose_scan_paths_and_json(recording):
    path, msgs, _ = recording
    got, _ = read_back(path)
    last = [m for m in msgs if m["kind"] == "frame"][-1]
    x, y, th = last["pose"]
    p = got["/robot/pose"][-1][2]
    assert (p.pose.position.x, p.pose.position.y) == pytest.approx((x, y))
    assert 2 * math.atan2(p.pose.orientation.z, p.pose.orientation.w) == pytest.approx(th)
    scan = got["/sonar"][-1][2]
    assert scan.frame_id == "robot" and len(scan.ranges) == 16
    assert list(scan.ranges) == pytest.approx([r + MOUNT for r in last["sonar"]])
    assert (scan.start_angle, scan.end_angle) == pytest.approx((0.0, math.radians(337.5)))
    assert list(scan.intensities) == [1.0 if i == 3 else 0.0 for i in range(16)]
    tf = got["/tf"][-1][2]
    assert (tf.parent_frame_id, tf.child_frame_id) == ("map", "robot")
    # the trajectory: at most 1 Hz, the last one (written at close) ends at the last pose
    traj = got["/paths/trajectory"]
    gaps = np.diff([t for t, _, _ in traj[:-1]])
    assert len(traj) >= 4 and np.all(gaps >= 1_000_000_000)
    end = traj[-1][2].poses[-1].position
    assert (end.x, end.y) == pytest.approx((x, y))
    d = got["/paths/descent"][0][2]
    assert [(q.position.x, q.position.y) for q in d.poses] == [(0.0, 3.5), (0.5, 3.5), (1.0, 3.6)]
    rule = got["/controller/rule"][-1][2]
    assert rule["rule"] == "follow" and rule["link"]["commands"] == last["seq"]
    assert rule["state"]["heading_error"] is None and "pose" not in rule
    assert got["/planner/status"][0][2]["status"]["sweeps"] == 1


def _read_linear(path, times=False):
    """The rules' ``seq`` (with ``times``: and log times in seconds) read in order from
    a file that may lack its summary, as spott-replay reads it: up to where it ends."""
    from mcap.reader import NonSeekingReader
    seqs = []
    if not Path(path).exists():         # not yet created
        return seqs
    with open(path, "rb") as f:
        try:
            for _, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                if channel.topic == "/controller/rule":
                    seq = json.loads(message.data)["seq"]
                    seqs.append((seq, message.log_time / 1e9) if times else seq)
        except Exception:               # the file ends inside a record: the reader stops
            pass
    return seqs


def test_a_recording_never_closed_holds_all_but_its_last_second(tmp_path):
    """What a SIGKILL leaves: the recorder finishes a chunk every FLUSH_S of the run,
    so an unclosed file holds every tick older than that, in order."""
    from controller.record import FLUSH_S
    path = tmp_path / "open.mcap"
    rec = Recorder(path)
    frames_sent = [m for m in synthetic_run(80) if (rec.send(m) or True) and m["kind"] == "frame"]
    seqs = _read_linear(path)             # rec is not closed: as a killed controller left it
    last_unix = frames_sent[-1]["unix"]
    held = [m["seq"] for m in frames_sent if m["unix"] <= last_unix - FLUSH_S]
    assert seqs[: len(held)] == held and len(held) >= 60, (seqs, len(held))
    rec.close()
    assert _read_linear(path) == [m["seq"] for m in frames_sent]


def test_a_quiet_recorder_thread_writes_what_it_has(tmp_path):
    """No new message for FLUSH_S: the thread finishes the chunk, so a controller that
    hangs and is then killed leaves its last ticks on disk too."""
    from controller.record import FLUSH_S, InThread
    path = tmp_path / "quiet.mcap"
    queued = InThread(Recorder(path))
    for m in synthetic_run(8):
        queued.send(m)
    deadline = time.monotonic() + 10 * FLUSH_S + 20
    while _read_linear(path) != list(range(8)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _read_linear(path) == list(range(8))
    queued.close()


def test_an_unwritable_path_is_an_oserror(tmp_path):
    with pytest.raises(OSError) as e:
        Recorder(tmp_path / "no-such-dir" / "run.mcap")
    assert e.value.strerror                  # the controller's one line says why


def test_a_malformed_message_is_skipped_not_raised(tmp_path, capsys):
    rec = Recorder(tmp_path / "run.mcap")
    rec.send(map_msg(T0))
    rec.send({"kind": "frame", "unix": T0 + 1, "pose": [1.0]})          # left out whole
    rec.send({**frame_msg(T0 + 2, 1, [0.0, 3.0, 0.0]), "bearings": None})
    rec.send(frame_msg(T0 + 3, 1, [0.0, 3.0, 0.0]))
    rec.send({"kind": "something-else", "unix": T0 + 4})
    rec.close()
    rec.close()                                             # twice: a no-op
    assert rec.counts["/robot/pose"] == rec.counts["/controller/rule"] == 1
    assert rec.skipped["bad frame"] == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1      # one warning a kind


@pytest.mark.slow
def test_a_long_trajectory_is_thinned_and_ends_at_the_robot(tmp_path):
    from controller.record import MAX_TRAJECTORY
    rec = Recorder(tmp_path / "run.mcap")
    rec.send(map_msg(T0))
    for k in range(3 * MAX_TRAJECTORY):          # 0.1 m a tick: every pose is kept, then thinned
        rec.send(frame_msg(T0 + TICK * (k + 1), k, [0.1 * k, 3.5, 0.0]))
    rec.send(frame_msg(T0 + TICK * (3 * MAX_TRAJECTORY + 1), 0, [0.1 * (3 * MAX_TRAJECTORY - 1) + 0.01,
                                                               3.5, 1.0]))
    rec.close()
    t = rec.trajectory
    assert MAX_TRAJECTORY // 2 <= len(t) <= MAX_TRAJECTORY and t[0][:2] == [0.0, 3.5]
    assert t[-1] == [0.1 * (3 * MAX_TRAJECTORY - 1) + 0.01, 3.5, 1.0]     # 1 cm on: the tail moved
    got, _ = read_back(tmp_path / "run.mcap")
    assert len(got["/paths/trajectory"][-1][2].poses) == len(t)


def test_send_cost_and_size_of_a_demo_sized_run(tmp_path):
    """45 s of the demo's traffic on its 120 x 200 map (a field at 3 Hz that never
    repeats, a sonar map at 2 Hz): the file stays under 20 MB.  The cost of send()
    is printed, not asserted (run with -s to see it)."""
    path = tmp_path / "demo.mcap"
    rec = Recorder(path)
    rec.send(map_msg(T0, 120, 200, 0.1, (0.0, 0.0)))
    per_tick, frame_s = [], []
    for k in range(450):
        u = T0 + 0.1 * (k + 1)
        msgs = [frame_msg(u, k, [1.0 + 0.04 * k, 6.0, 0.0])]
        if k % 5 == 0:
            msgs.append(sonar_map_msg(u, 120, 200, k=1 + k % 7))
        if k % 3 == 0:
            msgs.append({"kind": "planner", "unix": u, "status": {"sweeps": k, "levels": [1, 2, 3]}})
        if k % 3 == 1:
            msgs.append(field_msg(u, 0, (120, 200), (0, 0), 1, seed=k))
            msgs.append({"kind": "path", "unix": u, "level": 0, "from": [1.0, 6.0],
                         "points": [[1.0 + 0.1 * i, 6.0] for i in range(150)]})
        t = time.perf_counter()
        for m in msgs:
            t1 = time.perf_counter()
            rec.send(m)
            if m["kind"] == "frame":
                frame_s.append(time.perf_counter() - t1)
        per_tick.append(time.perf_counter() - t)
    t = time.perf_counter()
    rec.close()
    close_s = time.perf_counter() - t
    size = path.stat().st_size
    tick = np.asarray(per_tick) * 1e3
    print(f"\nrecorder, 450 ticks of demo-sized traffic: send() of a frame "
          f"{np.mean(frame_s) * 1e6:.0f} us mean; all sends of a tick {tick.mean():.2f} ms mean, "
          f"p99 {np.percentile(tick, 99):.2f} ms, max {tick.max():.2f} ms (of a 100 ms tick); "
          f"close {close_s * 1e3:.0f} ms; file {size / 1e6:.2f} MB")
    assert rec.counts["/robot/pose"] == 450 and rec.counts["/field/level_0"] == 150
    assert size <= 20e6


# -- spott-replay -------------------------------------------------------------------------

def _replay(argv, capsys):
    code = replay.main([str(a) for a in argv])
    err = capsys.readouterr().err
    return code, err.strip().splitlines()


def _only_a_map(path):
    rec = Recorder(path)
    rec.send(map_msg(T0))
    rec.close()
    return path


@pytest.mark.parametrize("case, words", [
    ("missing", "cannot read"),
    ("not-mcap", "not an MCAP file"),
    ("no-pose", "no /robot/pose"),
    ("gif-dir", "--gif"),
    ("gif-no-dir", "no such directory"),
    ("no-output", "nothing to write"),
    ("bad-fps", "positive"),
])
def test_replay_bad_input_one_line_exit_1(case, words, tmp_path, recording, capsys):
    good, gif = recording[0], tmp_path / "run.gif"
    junk = tmp_path / "junk.mcap"
    junk.write_text("not a recording\n")
    argv = {"missing": [tmp_path / "missing.mcap", "--gif", gif],
            "not-mcap": [junk, "--gif", gif],
            "no-pose": [_only_a_map(tmp_path / "map.mcap"), "--gif", gif],
            "gif-dir": [good, "--gif", tmp_path],
            "gif-no-dir": [good, "--gif", tmp_path / "nodir" / "run.gif"],
            "no-output": [good],
            "bad-fps": [good, "--gif", gif, "--fps", "0"]}[case]
    code, lines = _replay(argv, capsys)
    assert code == 1
    assert len(lines) == 1 and lines[0].startswith("spott-replay: error:") and words in lines[0], lines
    assert not gif.exists()


def test_replay_mp4_without_ffmpeg(tmp_path, recording, capsys, monkeypatch):
    monkeypatch.setattr(replay.shutil, "which", lambda name: None)
    code, lines = _replay([recording[0], "--mp4", tmp_path / "run.mp4"], capsys)
    assert code == 1 and len(lines) == 1 and "ffmpeg" in lines[0]


def test_replay_as_a_command_no_traceback(tmp_path):
    """The console script's path: python -m controller.replay on bad input."""
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 40)        # the magic, then nonsense
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    for argv in ([str(tmp_path / "missing.mcap"), "--gif", "x.gif"], [str(junk), "--gif", "x.gif"]):
        r = subprocess.run([sys.executable, "-m", "controller.replay", *argv], cwd=tmp_path,
                           env=env, capture_output=True, text=True, timeout=60)
        assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
        assert r.stderr.startswith("spott-replay: error:")


@pytest.mark.slow
def test_replay_writes_an_animated_gif(tmp_path, recording, capsys):
    from PIL import Image
    gif = tmp_path / "run.gif"
    code, lines = _replay([recording[0], "--gif", gif, "--speed", "2"], capsys)
    assert code == 0, lines
    with Image.open(gif) as im:
        n = im.n_frames
        assert im.format == "GIF"
    # 39 poses 0.125 s apart: 4.75 s of run at 5 frames a second
    assert n == int(38 * TICK * 5) + 1 and n > 1
    assert lines == [f"spott-replay: wrote {gif} ({n} frames)"]


@pytest.mark.slow
def test_replay_of_a_recording_cut_short(tmp_path, recording, capsys):
    """A controller killed mid-run leaves no summary: what was written still replays."""
    data = recording[0].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    gif = tmp_path / "cut.gif"
    code, lines = _replay([cut, "--gif", gif], capsys)
    assert code == 0 and gif.exists(), lines
    assert lines[0].startswith(f"spott-replay: warning: {cut} ends early") and len(lines) == 2
