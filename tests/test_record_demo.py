"""spott-demo --record end to end (slow): the demo recorded, every channel and one
clock, and a demo whose controller is killed (SIGKILL) leaving a file that still
reads up to its last second.  The recorder's own cases are test_record.py's."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from conftest import read_lines, tagged_process
from test_record import CHANNELS, DEMO_CHANNELS, ROOT, _read_linear, read_back

from controller import replay

# -- end to end (slow) --------------------------------------------------------------------

def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.pop("DISPLAY", None)
    return env


DEMO = [sys.executable, "-m", "controller.demo"]


@pytest.mark.slow
def test_a_demo_whose_controller_is_killed_leaves_a_readable_recording(tmp_path):
    """spott-demo --record, its controller SIGKILLed mid-drive: the demo says so in one
    line, and the MCAP, without its summary, holds every tick from the first up to at
    most a few seconds before the kill, in order (the recorder finishes a chunk every
    FLUSH_S; before, a run's first megabyte, about a minute, stayed in memory)."""
    from controller.record import FLUSH_S
    run = tmp_path / "run.mcap"
    tag = os.urandom(8).hex()
    p = read_lines(subprocess.Popen(DEMO + ["--record", str(run), "--timeout", "120"],
                                    cwd=ROOT, env={**_env(), "SPOTT_TEST_TAG": tag},
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    try:
        victim = tagged_process(tag, "spott-controller", timeout=120)
        end = time.monotonic() + 120
        while not _read_linear(run) and time.monotonic() < end:     # the first chunk is out
            assert p.poll() is None, p.returncode
            time.sleep(0.2)
        assert _read_linear(run), "no tick on disk within 120 s"
        time.sleep(4 * FLUSH_S)       # longer than a chunk's time: the next ones are out too
        killed = time.time()
        os.kill(victim, signal.SIGKILL)
        assert p.wait(timeout=60) == 1
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    err = []
    while (line := p.lines.get(timeout=10)) is not None:
        err.append(line)
    assert err[-1] == "spott-demo: error: spott-controller exited with status -9\n", err[-3:]
    ticks = _read_linear(run, times=True)
    # every tick from the first (seq 1), in order
    assert [seq for seq, _ in ticks] == list(range(1, len(ticks) + 1)), ticks
    assert ticks[-1][1] >= killed - 3 * FLUSH_S, (killed, ticks[-1])


@pytest.mark.exclusive
@pytest.mark.slow
def test_the_demo_recorded(tmp_path):
    """spott-demo --record: every channel, one pose a tick (of those with telemetry),
    one clock, at most 20 MB; and it replays."""
    run, out_json = tmp_path / "run.mcap", tmp_path / "demo.json"
    # a short drive (the 45 s demo's size is bench_service --only-view's: 0.5 MB)
    r = subprocess.run(DEMO + ["--record", str(run), "--json", str(out_json), "--timeout", "120",
                               "--goal", "8", "6"],
                       cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(out_json.read_text())
    got, _ = read_back(run)
    assert DEMO_CHANNELS <= set(got), sorted(got)
    assert {t: v[0][1] for t, v in got.items() if t in CHANNELS} == \
        {t: CHANNELS[t] for t in got if t in CHANNELS}
    ticks = s["ticks"]
    assert len(got["/controller/rule"]) == ticks
    # one clock: every topic in time order, the ticks' t and log times agreeing with the
    # demo's run (its seconds), and every other topic inside the ticks' span
    for topic, msgs in got.items():
        times = [m[0] for m in msgs]
        assert times == sorted(times), topic
    rules = got["/controller/rule"]
    first, last = rules[0][0], rules[-1][0]
    assert abs((last - first) / 1e9 - (rules[-1][2]["t"] - rules[0][2]["t"])) < 0.05
    assert abs(rules[-1][2]["t"] - s["seconds"]) < 0.5, (rules[-1][2]["t"], s["seconds"])
    for topic, msgs in got.items():
        if topic not in ("/map",):
            assert first - 2e9 <= msgs[0][0] and msgs[-1][0] <= last + 2e9, topic
    # a tick before the first telemetry has no pose: only those few are missing
    assert ticks - 20 <= len(got["/robot/pose"]) <= ticks
    size = run.stat().st_size
    print(f"\nthe demo recorded: {ticks} ticks, {size / 1e6:.2f} MB, "
          + ", ".join(f"{t} {len(v)}" for t, v in sorted(got.items())))
    assert size <= 20e6
    gif = tmp_path / "run.gif"
    assert replay.main([str(run), "--gif", str(gif), "--fps", "2"]) == 0
