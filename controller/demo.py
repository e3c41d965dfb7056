"""``spott-demo``: the whole SPOTT loop as separate processes, started and stopped cleanly.

planner (harmonic-planner) <- ZeroMQ -> controller (spott-controller) <- UDP ->
radio-link <- UDP -> robot (sim-robot).  See docs/demo.md.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import socket
import sys
import tempfile
import time
from pathlib import Path

from harmonic_mpi import data

from .demo_png import draw_png
from .launch import (PLANNER_OPTIONS, PLANNER_READY_TIMEOUT, Child, LaunchError, PlannerProcess, held_port, kill_all,
                     reap_all, tool)

PROG = "spott-demo"
READY_TIMEOUT = 30.0        # seconds to wait for each ready line
BIND_TRIES = 3              # starts of the --live robot on a port picked for it
EXIT_REACHED, EXIT_FAILED, EXIT_NOT_REACHED = 0, 1, 3


class Interrupted(Exception):
    """SIGINT or SIGTERM reached the demo."""


# -- arguments ---------------------------------------------------------------------------

class _Parser(argparse.ArgumentParser):
    def error(self, message):           # one line, exit 1
        print(f"{PROG}: error: {message}", file=sys.stderr)
        sys.exit(EXIT_FAILED)


def _finite(kind, lo=None, hi=None, lo_open=False):
    def parse(text):
        try:
            x = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a{'n integer' if kind is int else ' number'}")
        if isinstance(x, float) and not math.isfinite(x):
            raise argparse.ArgumentTypeError(f"{text!r} is not finite")
        if lo is not None and (x <= lo if lo_open else x < lo):
            raise argparse.ArgumentTypeError(f"{text} must be {'>' if lo_open else '>='} {lo}")
        if hi is not None and x > hi:
            raise argparse.ArgumentTypeError(f"{text} must be <= {hi}")
        return x
    return parse


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Run the SPOTT loop: planner, robot, radio link "
                "and controller as separate processes (docs/demo.md).")
    num = _finite(float)
    p.add_argument("--map", default=str(data.path(data.DEMO_FLOOR)),
                   help="the a-priori map (default: the bundled demo floor)")
    p.add_argument("--world", default=str(data.path(data.DEMO_WORLD)),
                   help="the robot's world (default: the bundled one)")
    p.add_argument("--start", nargs=3, type=num, default=[1.0, 6.0, 0.0],
                   metavar=("X", "Y", "THETA"), help="start pose, world metres and radians")
    p.add_argument("--goal", nargs=2, type=num, default=[18.0, 3.0], metavar=("X", "Y"))
    p.add_argument("--ranks", type=_finite(int, 1), default=1, metavar="P",
                   help="planner processes: 1 (default) runs it alone; P >= 2 runs "
                        "mpiexec -n P harmonic-planner (rank 0 serves, P-1 relax)")
    p.add_argument("--supervise", action="store_true",
                   help="run the planner under harmonic-supervise: a job that fails (a rank "
                        "lost) is started again on the same endpoint, and the robot, stopped "
                        "meanwhile, carries on (docs/service.md)")
    p.add_argument("--window", type=_finite(int, 3), metavar="W",
                   help="the planner's field covers W x W cells around the robot and slides "
                        "with it; a far goal is projected onto its border (default: the whole map)")
    p.add_argument("--loss", type=_finite(float, 0.0, 1.0), default=0.0, metavar="P")
    p.add_argument("--latency", type=_finite(float, 0.0), default=0.005, metavar="S")
    p.add_argument("--seed", type=_finite(int, 0), default=0, metavar="N")
    p.add_argument("--live", action="store_true", help="a live matplotlib window")
    p.add_argument("--timeout", type=_finite(float, 0.0, lo_open=True), default=180.0, metavar="S")
    p.add_argument("--json", metavar="FILE", help="write the summary as JSON")
    p.add_argument("--png", metavar="FILE", help="draw the map, field and trajectory")
    p.add_argument("--view", metavar="[HOST:]PORT",
                   help="serve the live SPOTT page here (spott-view; docs/view.md)")
    p.add_argument("--view-token", metavar="T",
                   help="the page's token: needed for a non-loopback --view (else $SPOTT_VIEW_TOKEN)")
    p.add_argument("--record", metavar="FILE.mcap",
                   help="record the run as MCAP in Foxglove's schemas (docs/recording.md)")
    p.add_argument("--foxglove", metavar="[HOST:]PORT",
                   help="the controller serves the run live to Foxglove (loopback; docs/recording.md)")
    p.add_argument("--ui", metavar="ENDPOINT",
                   help="the controller's view endpoint (tcp://127.0.0.1:PORT or ipc://PATH), "
                        "for a program that watches and steers it (scripts/soak.py)")
    p.add_argument("--hold", action="store_true",
                   help="at the goal the robot waits for the next one from a view, until "
                        "--timeout (spott-controller --hold)")
    return p


# -- helpers -----------------------------------------------------------------------------

def _write_key(tmp: Path) -> Path:
    from harmonic_mpi.radio import write_new_key
    return write_new_key(tmp / "radio.key")


def _is_ready_json(line: str) -> bool:
    try:
        return isinstance(json.loads(line).get("ready"), dict)
    except (ValueError, AttributeError):
        return False


def link_summary(link: dict | None, robot: dict | None) -> dict:
    c2r = (link or {}).get("controller_to_robot", {})
    r2c = (link or {}).get("robot_to_controller", {})
    lost = sum(int(d.get("lost", 0)) + int(d.get("overflow", 0)) for d in (c2r, r2c))
    codec = (robot or {}).get("codec", {})
    rejected = sum(int(v) for k, v in codec.items() if k != "accepted")
    return {"sent": int(c2r.get("received", 0)), "lost": lost, "rejected": rejected}


def summary(ctrl: dict | None, link: dict | None, robot: dict | None) -> dict:
    ctrl = ctrl or {}
    return {"reached": bool(ctrl.get("reached", False)),
            "seconds": float(ctrl.get("seconds", 0.0)),
            "distance_m": float(ctrl.get("distance_m", 0.0)),
            "collisions": int(ctrl.get("collisions", (robot or {}).get("collisions", 0))),
            "commands": int(ctrl.get("commands", 0)),
            "levels_used": dict(ctrl.get("levels_used") or {}),
            "link": link_summary(link, robot),
            "replans": int(ctrl.get("replans", 0)),
            "deadline_misses": int(ctrl.get("deadline_misses", 0)),
            "ticks": _ticks(ctrl.get("rules")),
            # what a run that fell short spent its ticks on, and whether the planner was lost
            "rules": dict(ctrl.get("rules") or {}),
            "planner_reconnects": int(ctrl.get("planner_reconnects", 0)),
            # under --supervise: the job's restarts and the last cause (its status at the end)
            "planner_supervisor": ctrl.get("planner_supervisor"),
            "planner_errors": dict(ctrl.get("planner_errors") or {}),
            "no_direction": dict(ctrl.get("no_direction") or {}),
            "goal": ctrl.get("goal"), "loop_ms": ctrl.get("loop_ms"),
            **({"live": ctrl["live"]} if ctrl.get("live") else {})}     # --foxglove: what it sent


def _ticks(rules) -> int:
    """The controller's loop ticks: each tick selects exactly one rule."""
    return sum(int(v) for v in rules.values()) if isinstance(rules, dict) else 0


def summary_line(s: dict) -> str:
    head = "reached the goal" if s["reached"] else "did not reach the goal"
    link = s["link"]
    return (f"{head} in {s['seconds']:.1f} s, {s['distance_m']:.1f} m, "
            f"{s['collisions']} collisions, {s['replans']} replans, link: {link['sent']} sent, "
            f"{link['lost']} lost, {link['rejected']} rejected")


class Live:
    """A matplotlib window with the robot's pose, polled over the radio (status packets
    straight to the robot, as another sender). A no-op, with a note, without a display."""

    def __init__(self, map_file: str, robot_addr: str, key_file: Path):
        self.ok = False
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            print(f"{PROG}: note: --live needs a display (DISPLAY is not set); "
                  "running without the window", file=sys.stderr)
            return
        try:
            import matplotlib.pyplot as plt
            from harmonic_mpi.maps import load_map
            from harmonic_mpi.radio import Codec, load_key
            grid = load_map(map_file)
            h, w = grid.blocked.shape
            ox, oy = grid.origin
            r = grid.resolution
            plt.ion()
            self.fig, ax = plt.subplots()
            ax.imshow(grid.blocked, cmap="gray_r", extent=(ox, ox + w * r, oy, oy + h * r))
            (self.line,) = ax.plot([], [], "-", color="orange")
            self.xs, self.ys = [], []
            self.codec = Codec(load_key(key_file), sender=0x5D3E)
            host, port = robot_addr.rsplit(":", 1)
            self.addr = (host, int(port))
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.settimeout(0.05)
            self.plt = plt
            self.ok = True
        except Exception as e:
            # the window is optional: whatever stops it (a GUI backend raises its own
            # errors, e.g. tkinter's TclError) is reported and the demo runs on without it
            print(f"{PROG}: note: --live is off: {type(e).__name__}: {e}", file=sys.stderr)

    def update(self) -> None:
        if not self.ok:
            return
        try:
            self.sock.sendto(self.codec.pack("status", {}), self.addr)
            packet = self.codec.try_unpack(self.sock.recv(65536))
        except OSError:
            # no answer within the socket's 0.05 s (a lost datagram, a busy robot):
            # the window keeps its last pose and the next tick asks again
            packet = None
        if packet is not None and packet.kind == "status":
            x, y = packet.body["true_pose"][:2]     # signed by the robot: its own format
            self.xs.append(x)
            self.ys.append(y)
            self.line.set_data(self.xs, self.ys)
        self.plt.pause(0.01)


# -- the run -----------------------------------------------------------------------------

def _install_signals():
    def handler(signum, frame):
        raise Interrupted(signal.Signals(signum).name)
    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    return old


def _start_all(args, key: Path, detail_file: Path, children: list) -> tuple:
    """Start the planner, robot, link and controller, each once the one it needs is
    ready; every Child goes into ``children`` as soon as it exists."""
    options = ["--map", args.map, *PLANNER_OPTIONS]
    options += ["--window", str(args.window)] if args.window else []
    # port 0: the planner binds a port of its own choosing and names it when serving
    planner = PlannerProcess(options, ranks=args.ranks, prog=PROG, supervise=args.supervise)
    children.append(planner)

    def start_robot(bind, peer=None):
        argv = [tool("sim-robot"), "--world", args.world, "--bind", bind,
                "--start", *map(repr, args.start), "--key-file", str(key),
                "--seed", str(args.seed)] + (["--peer", peer] if peer else [])
        children.append(Child("sim-robot", argv))
        return children[-1]

    def start_link(robot_addr):
        children.append(Child("radio-link", [
            tool("radio-link"), "--listen", "127.0.0.1:0", "--robot", robot_addr,
            "--loss", repr(args.loss), "--latency", repr(args.latency),
            "--seed", str(args.seed)]))
        return children[-1]

    def robot_ready(robot):
        line = robot.wait_line(lambda s: "listening on" in s, READY_TIMEOUT)
        return line.rsplit("listening on", 1)[1].strip()

    if not args.live:
        robot = start_robot("127.0.0.1:0")
        planner_ep = planner.wait_endpoint(PLANNER_READY_TIMEOUT)
        robot_addr = robot_ready(robot)
        link = start_link(robot_addr)
        ready = json.loads(link.wait_line(_is_ready_json, READY_TIMEOUT))["ready"]
    else:
        # the live window asks the robot for its status directly; the robot answers
        # the asker but must keep sending telemetry to the link: a fixed --peer, so
        # the link starts first and needs the robot's port before the robot binds it
        for attempt in range(BIND_TRIES):
            with held_port(socket.SOCK_DGRAM) as port:  # nobody takes it while the link starts
                robot_addr = f"127.0.0.1:{port}"
                link = start_link(robot_addr)
                ready = json.loads(link.wait_line(_is_ready_json, READY_TIMEOUT))["ready"]
            robot = start_robot(robot_addr, peer=ready["radio"])
            try:
                robot_ready(robot)
                break
            except LaunchError:
                # another process took the port in the moment between: start both again
                if attempt == BIND_TRIES - 1 or not robot.said("cannot bind"):
                    raise
                for c in (robot, link):
                    c.stop()
                    children.remove(c)
        planner_ep = planner.wait_endpoint(PLANNER_READY_TIMEOUT)
    observers = (["--ui", args.ui or "tcp://127.0.0.1:0"] if args.view or args.ui else []) + \
        (["--record", args.record] if args.record else []) + (["--hold"] if args.hold else []) \
        + (["--foxglove", args.foxglove] if args.foxglove else [])
    ctrl = Child("spott-controller", [
        tool("spott-controller"), "--planner", planner_ep, "--robot", ready["listen"],
        "--map", args.map, "--goal", *map(repr, args.goal), "--key-file", str(key),
        "--timeout", repr(args.timeout), "--json", str(detail_file), *observers])
    children.append(ctrl)
    if args.foxglove:
        line = ctrl.wait_line(lambda s: "foxglove at" in s, READY_TIMEOUT)
        print(f"{PROG}: foxglove at {line.rsplit('foxglove at', 1)[1].strip()}", file=sys.stderr,
              flush=True)
    if args.view:
        line = ctrl.wait_line(lambda s: "views at" in s, READY_TIMEOUT)
        ui = line.rsplit("views at", 1)[1].strip()
        env = {"SPOTT_VIEW_TOKEN": args.view_token} if args.view_token else None
        view = Child("spott-view", [tool("spott-view"), "--controller", ui, "--planner", planner_ep,
                                    "--bind", args.view], env=env)
        children.append(view)
        url = view.wait_line(lambda s: "serving on" in s, READY_TIMEOUT).rsplit("serving on", 1)[1].strip()
        print(f"{PROG}: the live view is at {url}", file=sys.stderr, flush=True)
    return planner_ep, robot_addr, ready["listen"]


def run(args) -> int:
    tmp = Path(tempfile.mkdtemp(prefix="spott-demo-"))
    children: list[Child] = []
    old_handlers = _install_signals()
    try:
        key = _write_key(tmp)
        detail_file = tmp / "controller.json"
        planner_ep, robot_addr, link_addr = _start_all(args, key, detail_file, children)
        planner, robot, link, ctrl = (next(c for c in children if c.name == n) for n in
                                      ("harmonic-planner", "sim-robot", "radio-link",
                                       "spott-controller"))
        print(f"{PROG}: planner {planner_ep}, robot {robot_addr}, link {link_addr}; "
              f"running to ({args.goal[0]:g}, {args.goal[1]:g})", file=sys.stderr, flush=True)
        live = Live(args.map, robot_addr, key) if args.live else None
        view = next((c for c in children if c.name == "spott-view"), None)
        deadline = time.monotonic() + args.timeout + 30.0
        while ctrl.proc.poll() is None:
            for c in (planner, robot, link):
                if c.proc.poll() is not None:
                    raise LaunchError(f"{c.name} died unexpectedly with status "
                                    f"{c.proc.returncode}{c.tail()}")
            if view is not None and view.proc.poll() is not None:
                # the page is an observer: the run goes on without it, said once
                print(f"{PROG}: note: spott-view exited with status {view.proc.returncode}"
                      f"{view.tail()}; the run goes on", file=sys.stderr, flush=True)
                view = None
            if time.monotonic() > deadline:
                raise LaunchError(f"spott-controller did not finish within {args.timeout + 30:g} s")
            if live is not None:
                live.update()
            time.sleep(0.1)
        ctrl.stop()
        ctrl_summary = ctrl.last_json()
        if ctrl.proc.returncode not in (0, 3) or ctrl_summary is None:
            raise LaunchError(f"spott-controller exited with status {ctrl.proc.returncode}"
                            f"{ctrl.tail()}")
        field = _get_field(planner_ep) if args.png else None
        # shutdown order: view, link, robot, planner (controller is already gone)
        for c in children:
            if c.name == "spott-view":
                c.stop()
        link.stop()
        robot.stop()
        planner.stop()
        result = summary(ctrl_summary, link.last_json(), robot.last_json())
        detail = None
        if detail_file.exists():
            try:
                detail = json.loads(detail_file.read_text())
            except ValueError:
                detail = None
        if detail:                              # where a long run stood, and where it bumped
            result["last_pose"] = (detail.get("trajectory") or [None])[-1]
            result["collisions_at"] = detail.get("collisions_at")
        try:
            if args.json:
                Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
            if args.png:
                draw_png(args.png, args.map, detail, field, args.start, args.goal)
        except OSError as e:
            raise LaunchError(f"cannot write {e.filename}: {e.strerror}") from None
        print(summary_line(result), flush=True)
        return EXIT_REACHED if result["reached"] else EXIT_NOT_REACHED
    except LaunchError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr, flush=True)
        return EXIT_FAILED
    except Interrupted as e:
        print(f"{PROG}: interrupted ({e}), stopping every process", file=sys.stderr, flush=True)
        return 130
    finally:
        def kill_now(signum, frame):            # a second Ctrl-C: SIGKILL at once
            kill_all()
        for s in old_handlers:
            signal.signal(s, kill_now)
        try:
            for c in reversed(children):        # controller, link, robot, planner
                c.stop()
        finally:
            reap_all()
            for s, h in old_handlers.items():
                signal.signal(s, h)
            shutil.rmtree(tmp, ignore_errors=True)


def _get_field(endpoint: str) -> dict | None:
    """The planner's field for --png; None, with a note, when it gives none."""
    from harmonic_mpi.service.client import ClientError, PlannerClient
    try:
        with PlannerClient(endpoint, timeout=2.0, retries=2) as planner:
            return planner.request("get_field")
    except ClientError as e:        # no field yet (no_field), or no reply in time
        print(f"{PROG}: note: no field for the picture: {type(e).__name__}: {e}",
              file=sys.stderr)
        return None


def _check_view(p, args):
    """The page's bind and the live server's, checked before anything starts (spott-view
    and the controller check them again)."""
    from harmonic_mpi.errors import UserError
    from harmonic_mpi.service.protocol import is_loopback
    if args.foxglove:
        from .bind import live_bind
        try:
            live_bind(args.foxglove)
        except UserError as e:
            p.error(str(e))
    if not args.view:
        return
    from .bind import parse_bind
    try:
        host, _ = parse_bind(args.view)
    except UserError as e:
        p.error(str(e).replace("--bind", "--view"))
    if not is_loopback(host) and not (args.view_token or os.environ.get("SPOTT_VIEW_TOKEN")):
        p.error(f"--view {args.view}: a non-loopback bind needs --view-token (or $SPOTT_VIEW_TOKEN)")


def main(argv=None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    _check_view(p, args)
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
