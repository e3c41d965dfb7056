"""``sim-robot``: the simulated Nomad 200 behind a UDP socket speaking signed datagrams.

Exit status: 0 after SIGTERM/SIGINT or ``--duration`` (one JSON line of final
counters on stdout), 1 with a one-line message on stderr for bad input.
See docs/robot.md.
"""
from __future__ import annotations

import argparse
import json
import math
import select
import signal
import socket
import sys
import time

from harmonic_mpi.errors import UserError
from harmonic_mpi.errors import ArgumentParser as _Parser
from sim_robot.link import parse_address
from harmonic_mpi.lines import write_line
from harmonic_mpi.radio import Codec, RadioError, load_key
from sim_robot.robot import Robot, World

ROBOT_ID = 2                   # the controller is 1
MAX_READS_PER_TICK = 64        # a flood of datagrams cannot stall the simulation
MAX_CATCH_UP = 10              # steps run back to back after a stall; beyond, sim time slips
DROPS = ("bad-body", "unknown-kind", "out-of-order")
# A link cut must stop the robot within 0.5 s: this, plus a 20 ms step, plus braking
# from 0.5 m/s at Limits.brake (0.2 s), leaves 30 ms to spare; a 10 Hz controller
# trips it only by missing two commands in a row.
WATCHDOG_S = 0.25




def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="sim-robot", description="A simulated Nomad 200 over signed UDP datagrams.")
    p.add_argument("--world", required=True, metavar="FILE",
                   help="the true world: any map harmonic-plan reads (may hold obstacles the "
                        "controller's map lacks)")
    p.add_argument("--resolution", type=float, metavar="R",
                   help="metres per cell, replacing the map file's (e.g. 0.1 for the bundled office.map)")
    p.add_argument("--bind", required=True, metavar="HOST:PORT", help="UDP address (port 0: any free)")
    p.add_argument("--start", nargs=3, type=float, required=True, metavar=("X", "Y", "THETA"),
                   help="start pose: metres in the world frame, radians counter-clockwise from x")
    p.add_argument("--key-file", metavar="FILE", help="64 hex digits; default $SPOTT_RADIO_KEY")
    p.add_argument("--rate", type=float, default=50.0, help="simulation steps per second (50)")
    p.add_argument("--telemetry-rate", type=float, default=10.0, help="telemetry packets per second (10)")
    p.add_argument("--watchdog", type=float, default=WATCHDOG_S, metavar="S",
                   help="no valid command for S seconds: an emergency stop (default "
                        f"{WATCHDOG_S:g}: 2.5 periods of a 10 Hz controller)")
    p.add_argument("--seed", type=int, default=0, help="sonar noise and odometry drift seed")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S simulated seconds")
    p.add_argument("--peer", metavar="HOST:PORT",
                   help="send telemetry here (default: the sender of the last valid packet)")
    p.add_argument("--odom-drift", type=float, default=0.0, metavar="SIGMA",
                   help="odometry error: relative per step and rad per metre (default 0: exact)")
    return p


def check_args(args) -> None:
    def positive(value, option, most=math.inf):
        if not (math.isfinite(value) and 0 < value <= most):
            raise UserError(f"{option} {value:g}: must be a positive number"
                            + (f" up to {most:g}" if most < math.inf else ""))
    positive(args.rate, "--rate", 1000.0)
    positive(args.telemetry_rate, "--telemetry-rate", args.rate)
    positive(args.watchdog, "--watchdog")
    if args.duration is not None:
        positive(args.duration, "--duration")
    if args.resolution is not None:
        positive(args.resolution, "--resolution")
    if args.seed < 0:
        raise UserError(f"--seed {args.seed}: must be a non-negative integer")
    if not (math.isfinite(args.odom_drift) and args.odom_drift >= 0):
        raise UserError(f"--odom-drift {args.odom_drift:g}: must be a non-negative number")


def _finite_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


class Server:
    """The fixed-rate loop: read datagrams between ticks, step, send telemetry."""

    def __init__(self, robot: Robot, codec: Codec, sock: socket.socket, *, rate: float,
                 telemetry_rate: float, watchdog: float, duration: float | None = None,
                 peer: tuple[str, int] | None = None, clock=time.monotonic):
        self.robot, self.codec, self.sock = robot, codec, sock
        self.dt, self.telemetry_period = 1.0 / rate, 1.0 / telemetry_rate
        self.watchdog, self.duration, self.clock = watchdog, duration, clock
        self.fixed_peer = peer
        self.peer = peer
        self.drops = dict.fromkeys(DROPS, 0)
        self.commands = self.watchdog_stops = self.telemetry_sent = self.send_errors = 0
        self.slips = 0
        self.last_cmd = 0
        self.last_cmd_sender: int | None = None
        self.last_cmd_at: float | None = None      # monotonic seconds
        self.stopped_by_watchdog = False
        self.stop_reason: str | None = None
        self._next_telemetry = 0.0                 # sim seconds

    # -- receiving ------------------------------------------------------------------------
    def handle(self, data: bytes, addr) -> None:
        """Act on one datagram; anything refused is counted and changes nothing else."""
        pkt = self.codec.try_unpack(data)
        if pkt is None:
            return
        if pkt.kind == "cmd":
            body = pkt.body
            if set(body) != {"v", "w"} or not (_finite_number(body["v"]) and _finite_number(body["w"])):
                self.drops["bad-body"] += 1
                return
            now = self.clock()
            # A late datagram overtaken by a newer command must not undo it.  The codec
            # lets a sender restart its seq after 2 * max_age of silence; so do we.
            if (pkt.sender == self.last_cmd_sender and pkt.seq < self.last_cmd
                    and now - self.last_cmd_at < 2 * self.codec.max_age):
                self.drops["out-of-order"] += 1
                return
            self.robot.command(body["v"], body["w"])
            self.commands += 1
            self.last_cmd, self.last_cmd_sender, self.last_cmd_at = pkt.seq, pkt.sender, now
            self.stopped_by_watchdog = False
        elif pkt.kind == "status":
            if pkt.body:
                self.drops["bad-body"] += 1
                return
            self._send("status", self.counters(), addr)
        else:
            self.drops["unknown-kind"] += 1
            return
        if self.fixed_peer is None:
            self.peer = addr

    def _read(self, budget: int) -> int:
        """Read up to ``budget`` waiting datagrams; how many were read."""
        n = 0
        while n < budget:
            try:
                data, addr = self.sock.recvfrom(65536)     # whole datagram: the codec sizes it
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                n += 1                                     # e.g. an ICMP error; nothing to act on
                continue
            n += 1
            self.handle(data, addr)
        return n

    # -- sending --------------------------------------------------------------------------
    def _send(self, kind: str, body: dict, addr) -> bool:
        try:
            self.sock.sendto(self.codec.pack(kind, body), addr)
            return True
        except (RadioError, OSError):
            self.send_errors += 1
            return False

    def telemetry(self) -> dict:
        r = self.robot
        return {"t": round(r.t, 3), "unix": round(time.time(), 4),
                "pose": [round(p, 4) for p in r.odom],
                "v": round(r.v, 4), "w": round(r.w, 4),
                "sonar": [round(float(d), 3) for d in r.sonar()],
                "bumper": r.bumper, "collisions": r.collisions, "last_cmd": self.last_cmd,
                "stopped_by_watchdog": self.stopped_by_watchdog}

    def counters(self) -> dict:
        r = self.robot
        return {"t": round(r.t, 3), "pose": [round(p, 4) for p in r.odom],
                "true_pose": [round(p, 4) for p in r.pose], "v": round(r.v, 4), "w": round(r.w, 4),
                "bumper": r.bumper, "collisions": r.collisions, "commands": self.commands,
                "last_cmd": self.last_cmd, "watchdog_stops": self.watchdog_stops,
                "stopped_by_watchdog": self.stopped_by_watchdog, "telemetry_sent": self.telemetry_sent,
                "send_errors": self.send_errors, "slips": self.slips,
                "codec": dict(self.codec.stats), "dropped": dict(self.drops)}

    # -- the loop -------------------------------------------------------------------------
    def tick(self) -> None:
        r = self.robot
        if (self.last_cmd_at is not None and not self.stopped_by_watchdog
                and self.clock() - self.last_cmd_at > self.watchdog):
            r.emergency_stop()                  # brakes at Limits.brake: at rest 0.2 s later
            self.stopped_by_watchdog = True
            self.watchdog_stops += 1
        r.step(self.dt)
        if r.t + 1e-9 >= self._next_telemetry:
            self._next_telemetry = max(self._next_telemetry + self.telemetry_period, r.t)
            if self.peer is not None and self._send("telemetry", self.telemetry(), self.peer):
                self.telemetry_sent += 1
        if self.duration is not None and r.t + 1e-9 >= self.duration:
            self.stop_reason = "duration"

    def run(self) -> None:
        """Until ``stop_reason`` is set (by a signal handler or ``--duration``)."""
        next_tick = self.clock()
        budget = MAX_READS_PER_TICK
        while self.stop_reason is None:
            wait = next_tick - self.clock()
            if wait > 0:
                if budget <= 0:
                    time.sleep(wait)
                elif select.select([self.sock], [], [], wait)[0]:
                    budget -= self._read(budget)
                continue
            for _ in range(MAX_CATCH_UP):
                self.tick()
                next_tick += self.dt
                if self.stop_reason is not None or next_tick > self.clock():
                    break
            else:
                self.slips += 1                  # too far behind: let the sim time slip
                next_tick = self.clock() + self.dt
            budget = MAX_READS_PER_TICK


def _setup(args):
    check_args(args)
    peer = parse_address(args.peer, "--peer") if args.peer else None
    bind = parse_address(args.bind, "--bind", port_zero=True)
    try:
        key = load_key(args.key_file)
    except ValueError as e:                       # RadioKeyError: one line naming the problem
        raise UserError(str(e)) from None
    try:
        world = World.load(args.world, args.resolution)
    except ValueError as e:
        raise UserError(f"{args.world}: {e}") from None
    robot = Robot(world, args.start, seed=args.seed, odom_drift=args.odom_drift)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(bind)
    except OSError as e:
        sock.close()
        raise UserError(f"--bind {args.bind}: cannot bind: {e.strerror or e}") from None
    sock.setblocking(False)
    server = Server(robot, Codec(key, ROBOT_ID), sock, rate=args.rate,
                    telemetry_rate=args.telemetry_rate, watchdog=args.watchdog,
                    duration=args.duration, peer=peer)
    return server


def main(argv=None) -> int:
    try:
        server = _setup(build_parser().parse_args(argv))
    except UserError as e:
        print(f"sim-robot: error: {e}", file=sys.stderr)
        return 1

    def on_signal(signum, _frame):
        server.stop_reason = signal.Signals(signum).name

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, on_signal)
    host, port = server.sock.getsockname()
    print(f"sim-robot: listening on {host}:{port}", file=sys.stderr, flush=True)
    started = time.monotonic()
    try:
        server.run()
    finally:
        server.sock.close()
    final = {"exit": server.stop_reason, "wall_s": round(time.monotonic() - started, 3),
             **server.counters()}
    write_line(json.dumps(final))
    return 0


if __name__ == "__main__":
    sys.exit(main())
