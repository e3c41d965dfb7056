"""``spott-controller``: joins the planner service and the robot (docs/controller.md).

A fixed-rate loop (monotonic deadlines, zmq.Poller waits with timeouts).  Each tick:
telemetry in, planner replies in, sonar into the map database, changed cells and the
pose out to the planner, an asynchronous ``get_command``, the TR rule selected and its
action run, and one ``cmd`` to the robot.
"""
from __future__ import annotations

import json
import math
import signal
import socket
import sys
import time

import zmq

from harmonic_mpi.errors import UserError
from harmonic_mpi.errors import ArgumentParser as _Parser
from harmonic_mpi.geometry import wrap_angle
from harmonic_mpi.lines import write_line

from . import tr
from .behaviours import ACTIONS, DEFAULT_PROGRAM, STATE_NAMES
from .observers import Observers
from .planner_link import PlannerLink
from .series import Recent, Thinned, TickTimes
from .sonar_filter import BEARINGS, MOUNT_RADIUS, front_range
from .sonar_map import SonarMap
from .summary import RunStats, run_summary

CONTROLLER_ID = 1
LEFT, RIGHT = (3, 4, 5), (11, 12, 13)
GOAL_HOLD_S = 1.0
STOP_REPEATS = 5
CELLS_PER_REQUEST = 500      # obstacle cells per add/remove request (well under --max-frame)
EXIT_TIMEOUT = 3



def build_parser():
    p = _Parser(prog="spott-controller", description=__doc__.splitlines()[0])
    p.add_argument("--planner", required=True, metavar="ENDPOINT", help="planner service, tcp://HOST:PORT")
    p.add_argument("--robot", required=True, metavar="HOST:PORT", help="the robot's UDP address")
    p.add_argument("--map", required=True, metavar="FILE", help="the a-priori map (as the planner's)")
    p.add_argument("--goal", required=True, nargs=2, type=float, metavar=("X", "Y"),
                   help="goal in world metres")
    p.add_argument("--key-file", metavar="F", help="radio key, 64 hex digits (else $SPOTT_RADIO_KEY)")
    p.add_argument("--rules", metavar="FILE", help="TR program, YAML or JSON (default: built in)")
    p.add_argument("--rate", type=float, default=10.0, help="loop rate in Hz (default 10)")
    p.add_argument("--goal-tolerance", type=float, default=0.3, help="metres (default 0.3)")
    p.add_argument("--command-timeout", type=float, default=1.0,
                   help="planner_ok: a planner reply within this many seconds (default 1.0)")
    p.add_argument("--timeout", type=float, metavar="S", help="give up after S seconds (exit 3)")
    p.add_argument("--hold", action="store_true",
                   help="at the goal, stay and wait for the next one from a view (until "
                        "--timeout or a signal; exit 0 if any goal was reached)")
    p.add_argument("--json", metavar="FILE", help="write the summary, trajectory and obstacles here")
    p.add_argument("--curve-server-key", metavar="F", help="the planner's CURVE public key file")
    p.add_argument("--curve-client-key", metavar="F", help="this client's CURVE secret key file")
    p.add_argument("--ui", metavar="ENDPOINT",
                   help="serve views (spott-view) here: tcp://127.0.0.1:PORT (0: any) or ipc://PATH")
    p.add_argument("--record", metavar="FILE.mcap",
                   help="record the run as MCAP in Foxglove's schemas (docs/recording.md)")
    p.add_argument("--foxglove", metavar="[HOST:]PORT",
                   help="serve the run live to Foxglove on a WebSocket (loopback; docs/recording.md)")
    return p


def _address(text: str):
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise UserError(f"--robot {text}: expected HOST:PORT")
    try:
        port = int(port)
    except ValueError:
        port = -1
    if not 0 < port < 65536:
        raise UserError(f"--robot {text}: bad port")
    try:
        info = socket.getaddrinfo(host.strip("[]"), port, type=socket.SOCK_DGRAM)
    except socket.gaierror as e:
        raise UserError(f"--robot {text}: {e.strerror}") from None
    return info[0][0], info[0][4]


def _positive(name, value):
    if value is not None and not (math.isfinite(value) and value > 0):
        raise UserError(f"{name} {value:g}: must be a positive number")


class Controller:
    def __init__(self, args):
        from harmonic_mpi.maps import load_map
        from harmonic_mpi.radio import Codec, load_key
        from harmonic_mpi.service.client import Curve
        for name in ("rate", "goal_tolerance", "command_timeout", "timeout"):
            _positive("--" + name.replace("_", "-"), getattr(args, name))
        if args.rate > 100:
            raise UserError(f"--rate {args.rate:g}: at most 100 Hz")
        if not all(math.isfinite(g) for g in args.goal):
            raise UserError("--goal: must be finite")
        if not args.planner.startswith(("tcp://", "ipc://", "inproc://")):
            raise UserError(f"--planner {args.planner}: expected tcp://HOST:PORT")
        if bool(args.curve_server_key) != bool(args.curve_client_key):
            raise UserError("--curve-server-key and --curve-client-key go together")
        self.args = args
        self.family, self.robot_addr = _address(args.robot)
        grid = load_map(args.map)
        self.grid = grid
        gx, gy = args.goal
        (ox, oy), r = grid.origin, grid.resolution
        if not (ox <= gx < ox + grid.width * r and oy <= gy < oy + grid.height * r):
            raise UserError(f"--goal {gx:g} {gy:g}: outside the map")
        self.goal = (gx, gy)
        self.program = (tr.load(args.rules, ACTIONS, STATE_NAMES) if args.rules
                        else tr.build(DEFAULT_PROGRAM, ACTIONS, STATE_NAMES, origin="built-in"))
        goal_rules = [rl.name for rl in self.program.rules if "at_goal" in rl.when.names]
        self.goal_rule = goal_rules[0] if goal_rules else self.program.rules[0].name
        try:
            self.codec = Codec(load_key(args.key_file), CONTROLLER_ID)
        except ValueError as e:
            raise UserError(str(e)) from None
        curve = None
        if args.curve_server_key:
            try:
                curve = Curve.from_files(args.curve_server_key, args.curve_client_key)
            except (OSError, ValueError) as e:
                raise UserError(f"CURVE keys: {e}") from None
        self.sonar = SonarMap(grid)
        self.mapdb = self.sonar.db
        self.ctx = zmq.Context()
        self.link = PlannerLink(args.planner, curve=curve, context=self.ctx)
        self.udp = socket.socket(self.family, socket.SOCK_DGRAM)
        self.udp.setblocking(False)
        self.udp.bind(("::" if self.family == socket.AF_INET6 else "0.0.0.0", 0)
                      if not self.robot_addr[0].startswith("127.") else ("127.0.0.1", 0))
        self.stopping = None             # the signal's name once one arrives
        # state
        self.tele = None                 # the latest telemetry body
        self.tele_new = False
        self.pending_tele = []
        self.replies = []                # planner replies read while waiting
        self.command = None              # the last get_command reply
        self.command_at = None           # monotonic time it arrived
        self.run_stats = RunStats()
        self.trajectory, self.speeds = Thinned(), Thinned()   # bounded: controller/series.py
        self.last_pose = None
        self.goal_held_since = None
        self.events = Recent()
        self.collisions_at = Recent()    # [t, x, y] of each new bump the robot counted
        # what observers are shown (controller/frames.py)
        self.ticks, self.tele_unix, self.last_state = 0, None, None
        self.bearings = BEARINGS
        self.mount_radius = self.footprint = MOUNT_RADIUS
        self.user_rects = []             # obstacles a view added, world metres
        self.goals = Recent([[0.0, gx, gy]])   # the goal and each change of it: [t, x, y]
        self.busy = TickTimes()          # seconds each tick spent working (not waiting)
        self.curve = curve
        self.observers = Observers(self, ui=args.ui, record=args.record, curve=curve,
                                   foxglove=args.foxglove)

    # -- input ----------------------------------------------------------------------

    def _drain_udp(self):
        while True:
            try:
                data, _ = self.udp.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:              # e.g. ICMP port unreachable before the robot is up
                return
            pkt = self.codec.try_unpack(data)
            if pkt is not None and pkt.kind == "telemetry" and isinstance(pkt.body, dict):
                self.pending_tele.append((time.time(), pkt.body))

    def _take_telemetry(self, now):
        for arrived, body in self.pending_tele:
            try:
                x, y, th = (float(v) for v in body["pose"])
                sonar = [float(v) for v in body["sonar"]]
                if len(sonar) != 16:
                    raise ValueError
            except (KeyError, TypeError, ValueError):
                continue
            if self.last_pose is not None:
                self.run_stats.distance += math.hypot(x - self.last_pose[0], y - self.last_pose[1])
            self.last_pose = (x, y, th)
            self.tele, self.tele_new = {**body, "pose": (x, y, th), "sonar": sonar}, True
            self.tele_unix = arrived
            t = round(now - self.t0, 3)
            bumps = int(body.get("collisions", 0) or 0)
            if bumps > self.run_stats.collisions:        # where and when, for a run that fell short
                self.collisions_at.append([t, round(x, 3), round(y, 3)])
            self.run_stats.collisions = max(self.run_stats.collisions, bumps)
            self.trajectory.append([t, x, y, th])
            self.speeds.append([t, float(body.get("v", 0.0)), float(body.get("w", 0.0))])
        self.pending_tele.clear()

    def _take_replies(self, now):
        replies, self.replies = self.replies + self.link.poll(), []
        for kind, reply in replies:
            if reply.get("type") == "error":
                self.run_stats.planner_errors[str(reply.get("reason"))] += 1
                continue
            if kind == "get_command":
                self.command, self.command_at = reply, now
                if reply.get("direction") is not None and reply.get("level") is not None:
                    self.run_stats.levels_used[str(reply["level"])] += 1
                elif reply.get("direction") is None:
                    self.run_stats.no_direction.count(reply.get("note"))
        if self.link.reconnected:
            self.link.reconnected = False
            self.events.append([round(now - self.t0, 3), "planner-up"])
            self._send_state()

    # -- output ---------------------------------------------------------------------

    def _send_cells(self, kind, cells):
        pts = self.sonar.to_world(cells)
        for i in range(0, len(pts), CELLS_PER_REQUEST):
            if self.link.send(kind, cells=pts[i:i + CELLS_PER_REQUEST]) is not None:
                self.run_stats.replans += 1

    def _send_state(self):
        """The goal, every discovered obstacle and the pose: at start and after a reconnect."""
        self.link.send("set_goal", x=self.goal[0], y=self.goal[1])
        found = self.sonar.sent_cells()
        if found:
            self._send_cells("add_obstacles", found)
        if self.user_rects:
            self.link.send("add_obstacles", rects=[list(r) for r in self.user_rects])
        if self.last_pose is not None:
            self.link.send("set_robot", x=self.last_pose[0], y=self.last_pose[1], theta=self.last_pose[2])

    # -- what views steer (controller/observers.py, through these only) ----------------

    def set_goal(self, x: float, y: float, now: float) -> None:
        """A new goal, world metres (checked by the caller): the planner is told."""
        self.goal, self.goal_held_since = (x, y), None
        self.goals.append([round(now - self.t0, 3), x, y])
        self.events.append([round(now - self.t0, 3), "goal-set"])
        self.link.send("set_goal", x=x, y=y)

    def add_rect(self, r: list, now: float) -> bool:
        """An obstacle drawn by a view, [x0, y0, x1, y1] m; False if already held."""
        if r in self.user_rects:
            return False
        self.user_rects.append(r)
        self.events.append([round(now - self.t0, 3), "obstacle-added"])
        self.link.send("add_obstacles", rects=[r])
        self.run_stats.replans += 1
        return True

    def remove_rect(self, r: list, now: float) -> bool:
        """A view's obstacle taken away; False if it held none such.  The planner clears
        the rectangle's cells, so the sonar's own finds inside it are told again."""
        if r not in self.user_rects:
            return False
        self.user_rects.remove(r)
        self.events.append([round(now - self.t0, 3), "obstacle-removed"])
        self.link.send("remove_obstacles", rects=[r])
        self.run_stats.replans += 1
        found = self.sonar.sent_cells(r)
        if found:
            self._send_cells("add_obstacles", found)
        return True

    def _send_cmd(self, v, w):
        try:
            self.udp.sendto(self.codec.pack("cmd", {"v": float(v), "w": float(w)}), self.robot_addr)
            self.run_stats.commands += 1
        except OSError:
            self.run_stats.send_errors += 1

    # -- the tick -------------------------------------------------------------------

    def state(self, now) -> dict:
        s = self.tele
        if s is None:
            x, y, th = self.goal[0] + 1e6, self.goal[1], 0.0
            sonar, bumper = [6.5] * 16, False      # no telemetry yet: has_command is false
        else:
            (x, y, th), sonar, bumper = s["pose"], s["sonar"], bool(s.get("bumper"))
        dist = math.hypot(self.goal[0] - x, self.goal[1] - y)
        cmd = self.command
        direction = None if cmd is None else cmd.get("direction")
        has = direction is not None and s is not None
        return {
            "at_goal": s is not None and dist <= self.args.goal_tolerance,
            "bumper": bumper,
            "front_range": self._front_range(sonar),
            "left_range": min(sonar[i] for i in LEFT),
            "right_range": min(sonar[i] for i in RIGHT),
            "planner_ok": self.link.ok(self.args.command_timeout),
            "command_age": (now - self.command_at) if self.command_at is not None else 1e9,
            "has_command": has,
            "heading_error": wrap_angle(math.atan2(direction[1], direction[0]) - th) if has else 0.0,
            "goal_distance": dist,
        }

    _front_range = staticmethod(front_range)

    def tick(self, now):
        self._take_telemetry(now)
        self._take_replies(now)
        self.observers.steer(now)
        if self.tele_new:
            self.tele_new = False
            pose = self.tele["pose"]
            added, cleared = self.sonar.learn(pose, self.tele["sonar"])
            if self.link.up:
                if added:
                    self._send_cells("add_obstacles", added)
                if cleared:
                    self._send_cells("remove_obstacles", cleared)
            self.link.send("set_robot", x=pose[0], y=pose[1], theta=pose[2])
        if self.last_pose is not None and not self.link.outstanding("get_command"):
            self.link.send("get_command")
        s = self.state(now)
        rule = self.program.select(s)
        self.run_stats.rules[rule.name] += 1
        v, w = ACTIONS[rule.do](s)
        self._send_cmd(v, w)
        self.last_state = s
        self.ticks += 1
        if self.observers:
            self.observers.publish(now, rule, v, w)
        if rule.name == self.goal_rule:
            if self.goal_held_since is None:
                self.goal_held_since = now
            return now - self.goal_held_since >= GOAL_HOLD_S
        self.goal_held_since = None
        return False

    def run(self) -> int:
        self.t0 = time.monotonic()
        self.started_unix = time.time()
        period = 1.0 / self.args.rate
        self.observers.start()
        end = None if self.args.timeout is None else self.t0 + self.args.timeout
        poller = zmq.Poller()
        poller.register(self.udp, zmq.POLLIN)
        self._send_state()
        reached = timed_out = False
        deadline = self.t0
        was_up = True
        try:
            while self.stopping is None:
                now = time.monotonic()
                if now - deadline > period / 2:
                    self.run_stats.deadline_misses += 1
                self._drain_udp()
                done = self.tick(now)
                self.busy.append(time.monotonic() - now)
                if done and not reached:
                    reached = True
                    self.events.append([round(now - self.t0, 3), "goal-reached"])
                if done and not self.args.hold:
                    break
                if was_up and not self.link.up:
                    self.events.append([round(now - self.t0, 3), "planner-down"])
                was_up = self.link.up
                if end is not None and now >= end:
                    timed_out = True
                    break
                deadline += period
                if deadline < time.monotonic():        # late: skip the missed ticks
                    deadline = time.monotonic()
                self._wait(poller, deadline)
        finally:
            for _ in range(STOP_REPEATS):
                self._send_cmd(0.0, 0.0)
            self.finish(reached)
        return 0 if reached or not timed_out else EXIT_TIMEOUT

    def _wait(self, poller, deadline):
        """Until the deadline, read what arrives (telemetry, planner replies); the next
        tick acts on it.  Every wait is a poll with a timeout."""
        while self.stopping is None and (left := deadline - time.monotonic()) > 0:
            sock = self.link.sock           # the link may open a fresh one in poll()
            poller.register(sock, zmq.POLLIN)
            try:
                events = dict(poller.poll(max(1, math.ceil(left * 1e3))))
            finally:
                poller.unregister(sock)
            if sock in events:
                self.replies.extend(self.link.poll())
            if events:
                self._drain_udp()

    def summary(self, reached) -> dict:
        return run_summary(self, reached)

    def _planner_status(self) -> dict:
        """The planner's status from one request on a socket of its own, or {} when it
        does not answer within half a second: a run's summary says where its field was
        relaxed (rank 0's host, then each slave's) and how often its job restarted."""
        from harmonic_mpi.service.client import ClientError, PlannerClient
        try:
            with PlannerClient(self.args.planner, timeout=0.5, retries=1, curve=self.curve,
                               context=self.ctx) as c:
                return c.request("status")
        except (ClientError, zmq.ZMQError):
            return {}

    def finish(self, reached):
        self.observers.close()          # first: what the live server sent is final then
        out = self.summary(reached)
        if (live := self.observers.live_summary()) is not None:
            out["live"] = live
        status = self._planner_status()
        out["planner_hosts"] = status.get("hosts")
        out["planner_supervisor"] = status.get("supervisor")
        if self.stopping:
            out["signal"] = self.stopping
        write_line(json.dumps(out))
        if self.args.json:
            full = {**out, "started_unix": self.started_unix, "goals": list(self.goals),
                    "view_obstacles": self.user_rects,
                    "trajectory": self.trajectory, "speeds": self.speeds, "events": list(self.events),
                    "collisions_at": list(self.collisions_at),
                    "obstacles": self.sonar.to_world(self.sonar.found_cells())}
            try:
                with open(self.args.json, "w") as f:
                    json.dump(full, f)
            except OSError as e:
                print(f"spott-controller: cannot write {self.args.json}: {e.strerror}", file=sys.stderr)
        self.link.close()
        self.udp.close()
        self.ctx.term()


def main(argv=None) -> int:
    stop = {"sig": None, "ctl": None}

    def on_signal(signum, _frame):
        name = signal.Signals(signum).name
        stop["sig"] = name
        if stop["ctl"] is not None:
            stop["ctl"].stopping = name

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, on_signal)
    try:
        args = build_parser().parse_args(argv)
        ctl = Controller(args)
    except (UserError, OSError) as e:
        msg = " ".join(str(e).split())
        print(f"spott-controller: error: {msg}", file=sys.stderr)
        return 1
    stop["ctl"] = ctl
    ctl.stopping = stop["sig"]
    return ctl.run()


if __name__ == "__main__":
    sys.exit(main())
