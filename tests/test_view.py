"""The SPOTT GUI (docs/view.md): the controller's view endpoint, spott-view's checks,
a demo watched and steered over the page's WebSocket, and the page itself in a real
headless chromium: drawn, following the robot, and steered to a new goal."""
from __future__ import annotations

import asyncio
import json
import math
import os
import queue
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import pytest
import zmq

from conftest import ROOT, read_lines, tool
from controller.ui import SUBSCRIPTION_S, UiSocket
from controller.view.server import is_loopback, parse_bind, to_json
from harmonic_mpi.errors import UserError

sys.path.insert(0, str(ROOT / "scripts"))
from browser import PAGE_STATS_JS, headless_chromium  # noqa: E402

VIEW, DEMO = tool("spott-view"), tool("spott-demo")
ARTIFACTS = ROOT / "test-artifacts" / "view"
CLICKED_GOAL = (12.0, 6.1)          # mid-corridor between doors, on the way: the run ends there
OBSTACLE = (3.0, 9.0, 4.0, 10.0)    # in a room off the route


# -- pieces -------------------------------------------------------------------------------

def test_binds_and_json():
    assert parse_bind("8765") == ("127.0.0.1", 8765)
    assert parse_bind("0.0.0.0:0") == ("0.0.0.0", 0)
    assert parse_bind("[::1]:9") == ("::1", 9)
    for bad in ("x", "1:99999", "h:-1"):
        with pytest.raises(UserError, match="--bind"):
            parse_bind(bad)
    assert is_loopback("127.0.0.2") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("10.1.2.3") and not is_loopback("host")
    assert json.loads(to_json({"a": b"\x01\x02", "b": [math.inf, 1.5]})) == {"a": {"b64": "AQI="},
                                                                             "b": [None, 1.5]}


def test_the_descent_path_climbs_to_the_goal_around_walls():
    import numpy as np
    from controller.watch import descent, field_path
    from harmonic_mpi.service.protocol import pack_field
    h, w = 30, 40
    yy, xx = np.mgrid[0:h, 0:w]
    blocked = np.zeros((h, w), bool)
    blocked[15, :30] = True                               # a wall with a gap at the right
    # a field that is higher nearer the goal (25, 35) along paths around the wall
    log_v = -(np.abs(yy - 25) + np.abs(xx - 35) + np.where(yy < 15, 2 * (40 - xx), 0)) / 10.0
    log_v[25, 35] = 0.0
    log_v[blocked] = -np.inf
    path = descent(log_v, blocked, (2, 2))
    assert path[0] == (2, 2) and path[-1] == (35, 25)
    values = [log_v[y, x] for x, y in path]
    assert all(b > a for a, b in zip(values, values[1:]))          # every step climbs
    assert not any(blocked[y, x] for x, y in path)
    assert all(max(abs(x1 - x0), abs(y1 - y0)) == 1 for (x0, y0), (x1, y1) in zip(path, path[1:]))
    assert descent(log_v, blocked, (5, 15)) == [] and descent(log_v, blocked, (99, 0)) == []
    # on a field message: a 2x-downsampled window whose top-left is map cell (10, 4)
    msg = {**pack_field(log_v, blocked), "factor": 2, "origin": [10, 4]}
    pts = field_path(msg, {"shape": [100, 120], "resolution": 0.1, "origin": [0.0, 0.0]},
                     (0.1 * (10 + 2 * 2 + 1), 0.1 * (100 - (4 + 2 * 2 + 1)), 0.0))
    assert len(pts) == len(path) and pts[-1] == [round(0.1 * (10 + 35 * 2 + 1), 4),
                                                 round(0.1 * (100 - (4 + 25 * 2 + 1)), 4)]


@pytest.mark.parametrize("argv, says", [
    (["--controller", "tcp://127.0.0.1:1", "--bind", "0.0.0.0:0"], "needs --token"),
    (["--controller", "udp://x"], "--controller udp://x"),
    (["--controller", "tcp://127.0.0.1:1", "--token", "short"], "--token"),
    (["--controller", "tcp://127.0.0.1:1", "--bind", "nope"], "--bind nope"),
    ([], "--controller"),
])
def test_spott_view_refuses_bad_arguments_in_one_line(argv, says):
    if VIEW is None:
        pytest.skip("spott-view is not installed (pip install -e .)")
    got = subprocess.run([VIEW, *argv], capture_output=True, text=True, timeout=30,
                         env={k: v for k, v in os.environ.items() if k != "SPOTT_VIEW_TOKEN"})
    assert got.returncode == 1 and says in got.stderr, got.stderr
    assert len(got.stderr.strip().splitlines()) == 1 and "Traceback" not in got.stderr


def test_the_view_endpoint_binds_loopback_only():
    ctx = zmq.Context()
    try:
        for ep in ("tcp://0.0.0.0:0", "tcp://10.0.0.1:5", "udp://127.0.0.1:1"):
            with pytest.raises(UserError, match="--ui"):
                UiSocket(ctx, ep)
    finally:
        ctx.term()


def test_the_view_endpoint_subscribes_pushes_and_hands_on_steering():
    ctx = zmq.Context()
    now = [100.0]
    ui = UiSocket(ctx, "tcp://127.0.0.1:0", clock=lambda: now[0])
    view = ctx.socket(zmq.DEALER)
    view.setsockopt(zmq.LINGER, 0)
    view.connect(ui.endpoint)

    def ask(msg):
        view.send(msgpack.packb(msg) if isinstance(msg, dict) else msg)
        got, deadline = [], time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            got = ui.poll(lambda: {"map": {"shape": [1, 1]}})
            if view.poll(20):
                return got, msgpack.unpackb(view.recv())
        return got, None

    try:
        assert ask({"v": 1, "type": "subscribe", "id": 3})[1] == {
            "v": 1, "type": "subscribe_ok", "id": 3, "map": {"shape": [1, 1]}}
        ui.send({"kind": "frame", "seq": 1})
        assert view.poll(2000) and msgpack.unpackb(view.recv()) == {"kind": "frame", "seq": 1}
        # bad requests are answered and change nothing
        _, r = ask(b"\x00garbage")
        assert r["type"] == "error" and r["reason"] == "bad_request"
        _, r = ask({"v": 1, "type": "shutdown", "id": 4})
        assert r["reason"] == "unknown_type" and r["id"] == 4
        # steering goes to the tick with its peer, for the reply
        view.send(msgpack.packb({"v": 1, "type": "set_goal", "id": 5, "x": 1.0, "y": 2.0}))
        got, deadline = [], time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            got = ui.poll(dict)
            time.sleep(0.01)
        (peer, req), = got
        assert req["type"] == "set_goal" and req["x"] == 1.0
        ui.reply(peer, req, goal=[1.0, 2.0])
        assert view.poll(2000) and msgpack.unpackb(view.recv())["type"] == "set_goal_ok"
        # a view that stops renewing is dropped
        now[0] += SUBSCRIPTION_S + 0.1
        ui.send({"kind": "frame", "seq": 2})
        assert not view.poll(300) and not ui.views
    finally:
        view.close(0)
        ui.close()
        ctx.term()


# -- a demo with the view -----------------------------------------------------------------

class Demo:
    """spott-demo --view on loopback; the page's URL from its stderr."""

    def __init__(self, tmp: Path, *extra):
        if DEMO is None or VIEW is None:
            pytest.skip("spott-demo or spott-view is not installed (pip install -e .)")
        self.json = tmp / "demo.json"
        self.proc = subprocess.Popen([DEMO, "--view", "127.0.0.1:0", "--json", str(self.json),
                                      "--timeout", "120", *extra],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        read_lines(self.proc)
        self.lines = []
        self.url = self._wait("the live view is at", 60).rsplit("the live view is at", 1)[1].strip()

    def _wait(self, text, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = self.proc.lines.get(timeout=0.5)
            except queue.Empty:
                continue
            if line is None:
                break
            self.lines.append(line)
            if text in line:
                return line
        pytest.fail(f"spott-demo did not say {text!r}: {''.join(self.lines[-8:])}")

    def result(self, timeout=150) -> dict:
        out, _ = self.proc.communicate(timeout=timeout)
        assert self.proc.returncode in (0, 3), (self.proc.returncode, "".join(self.lines[-8:]), out)
        return json.loads(self.json.read_text())

    def close(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.fixture
def demo_factory(tmp_path):
    made = []

    def make(*extra):
        made.append(Demo(tmp_path, *extra))
        return made[-1]
    yield make
    for d in made:
        d.close()


async def _watch(url, seconds, steer=()):
    """Read the page's WebSocket for ``seconds`` as a page would, sending ``steer``."""
    import aiohttp
    ws_url = url.replace("http://", "ws://").split("?")[0].rstrip("/") + "/ws"
    token = url.split("token=")[1] if "token=" in url else None
    seen = {"kinds": {}, "replies": [], "frames": []}
    async with aiohttp.ClientSession() as s:
        async with s.ws_connect(ws_url, params={"token": token} if token else None) as ws:
            for req in steer:
                await ws.send_str(json.dumps(req))
            end = time.monotonic() + seconds
            while (left := end - time.monotonic()) > 0:
                try:
                    m = await ws.receive(timeout=left)
                except asyncio.TimeoutError:
                    break
                if m.type != aiohttp.WSMsgType.TEXT:
                    break
                msg = json.loads(m.data)
                seen["kinds"][msg["kind"]] = seen["kinds"].get(msg["kind"], 0) + 1
                if msg["kind"] == "hello":
                    seen["hello"] = msg
                elif msg["kind"] == "frame":
                    seen["frames"].append((time.time(), msg))
                elif msg["kind"] == "steer_reply":
                    seen["replies"].append(msg)
    return seen


@pytest.mark.exclusive
@pytest.mark.slow
def test_a_demo_is_watched_and_steered_over_the_socket(demo_factory):
    d = demo_factory("--goal", "8", "6")            # a short drive along the corridor
    bad = [{"type": "set_goal", "x": 500.0, "y": 1.0}, {"type": "set_goal", "x": "a", "y": 1},
           {"type": "add_obstacle", "rect": [1, 2]}, {"type": "fly"}]
    obstacle = {"type": "add_obstacle", "rect": list(OBSTACLE)}
    seen = asyncio.run(_watch(d.url, 6.0, steer=bad + [obstacle, obstacle]))
    hello = seen["hello"]
    assert hello["map"]["shape"] == [120, 200] and "b64" in hello["map"]["blocked"]
    for kind in ("frame", "planner", "field", "sonar_map", "path"):
        assert seen["kinds"].get(kind), (kind, seen["kinds"])
    frames = seen["frames"]
    span = frames[-1][0] - frames[0][0]
    assert len(frames) / span >= 5, (len(frames), span)       # 10 Hz, with room for a busy host
    # one clock: the robot sent the telemetry, the controller took it, then made the frame
    last = frames[-1][1]
    assert last["robot_unix"] <= last["tele_unix"] <= last["unix"] <= frames[-1][0], last
    poses = [f["pose"] for _, f in frames if f["pose"]]
    assert math.dist(poses[0][:2], poses[-1][:2]) > 0.3         # the robot drives
    replies = seen["replies"]
    assert [r["ok"] for r in replies] == [False, False, False, False, True, True], replies
    assert "outside the map" in replies[0]["message"] and "numbers" in replies[1]["message"]
    assert "set_goal, add_obstacle or remove_obstacle" in replies[3]["message"]
    assert frames[-1][1]["obstacles"] == [list(OBSTACLE)]      # held once, sent twice
    out = d.result()
    assert out["reached"] and out["collisions"] == 0


@pytest.mark.slow
def test_a_token_guards_the_page(demo_factory, tmp_path):
    import urllib.error
    import urllib.request
    token = "t0k3n-" + "9" * 20
    d = demo_factory("--view-token", token)
    assert d.url.endswith(f"?token={token}")
    base = d.url.split("?")[0]
    for url in (base, base + "?token=wrong", base + "ws"):
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(url, timeout=10)
        assert e.value.code == 403
    assert b"<canvas" in urllib.request.urlopen(d.url, timeout=10).read()


def test_spott_demo_refuses_an_open_view_without_a_token():
    if DEMO is None:
        pytest.skip("spott-demo is not installed (pip install -e .)")
    env = {k: v for k, v in os.environ.items() if k != "SPOTT_VIEW_TOKEN"}
    got = subprocess.run([DEMO, "--view", "0.0.0.0:8765"], capture_output=True, text=True,
                         timeout=30, env=env)
    assert got.returncode == 1 and "needs --view-token" in got.stderr
    assert "started" not in got.stderr and len(got.stderr.strip().splitlines()) == 1


# -- the page in a real browser -----------------------------------------------------------

def _poll(fn, timeout, what):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = fn()
        if got:
            return got
        time.sleep(0.1)
    pytest.fail(f"the page did not {what} within {timeout} s")


@pytest.mark.slow
def test_the_page_in_chromium_draws_follows_and_steers(demo_factory):
    driver, why = headless_chromium()
    if driver is None:
        pytest.skip(why)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    try:
        d = demo_factory()
        driver.get(d.url)
        js = driver.execute_script
        _poll(lambda: js("return window.spott && window.spott.firstPaint"), 20, "paint")
        nav = js("return performance.timing.navigationStart")
        stats = js("return {first: spott.firstPaint}")
        print(f"first paint {stats['first']:.0f} ms after navigation start ({nav})")
        # the map is drawn: a wall cell is the wall's grey, a corridor cell is not
        px = js("const [x, y] = toPx(%f, %f); return Array.from(ctx.getImageData(x, y, 1, 1).data)"
                % (0.05, 11.95))
        free = js("const [x, y] = toPx(%f, %f); return Array.from(ctx.getImageData(x, y, 1, 1).data)"
                  % (2.0, 6.8))
        assert px[:3] == [119, 119, 119] and free[:3] != [119, 119, 119], (px, free)
        first = _poll(lambda: js("return spott.drawnPose"), 20, "draw the robot")
        driver.save_screenshot(str(ARTIFACTS / "1-start.png"))
        _poll(lambda: math.dist(js("return spott.drawnPose")[:2], first[:2]) > 0.5, 40,
              "move the robot's drawn position")
        _poll(lambda: js("return spott.fieldsDrawn") >= 2, 20, "draw a field")
        # click the new goal where the page draws it
        x, y = js("return toPx(%f, %f)" % CLICKED_GOAL)
        from selenium.webdriver.common.action_chains import ActionChains
        canvas = driver.find_element("id", "world")
        w, h = canvas.size["width"], canvas.size["height"]
        scale = w / js("return world.width")
        ActionChains(driver).move_to_element_with_offset(
            canvas, x * scale - w / 2, y * scale - h / 2).click().perform()
        _poll(lambda: js("return spott.steerReplies.length"), 10, "answer the click")
        reply = js("return spott.steerReplies[0]")
        assert reply["ok"] and reply["request"] == "set_goal", reply
        goal = reply["reply"]["goal"]
        assert math.dist(goal, CLICKED_GOAL) < 0.1, goal
        _poll(lambda: js("return spott.goal") and math.dist(js("return spott.goal"), goal) < 1e-6, 5,
              "show the new goal")
        driver.save_screenshot(str(ARTIFACTS / "2-new-goal.png"))
        out = d.result()
        driver.save_screenshot(str(ARTIFACTS / "3-arrived.png"))
        page = js(PAGE_STATS_JS)
        (ARTIFACTS / "browser.json").write_text(json.dumps(page, indent=1))
        print("page:", page)
        assert js("return spott.errors") == 0
        assert out["reached"] and out["collisions"] == 0
        assert math.dist(out["goal"], CLICKED_GOAL) < 0.1, out["goal"]     # it went there
    finally:
        driver.quit()
