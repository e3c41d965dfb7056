"""How long the planner job takes to heal: from a slave's SIGKILL to the first
command of the job the supervisor starts in its place, split into its phases.

    python scripts/bench_recovery.py --json FILE [--png FILE] [--kills N] [--ranks P]
                                     [--map FILE] [--window W] [--netns | --compose]

``harmonic-supervise -- mpiexec -n P harmonic-planner`` serves the demo floor with the
demo's options (as ``spott-demo --ranks P --supervise``).  A client plays the
controller at 20 Hz: ``set_robot`` and ``get_command``, and ``set_goal`` again when a
reply says no goal is set (a new job knows nothing), reconnecting after a timeout.
The first job's start loads numba's cache (a cold cache compiles there, outside
the timings).  Then, N times (default 3), once the job steers, the last slave's worker
is killed with SIGKILL, and the new job's ``status`` gives the times of its
start-up (``status.startup``, rank 0's marks) and the supervisor's
(``status.supervisor``: when the lost job's exit was seen, when the new one was
started).  The phases, in order:

``notice``    the kill to the supervisor seeing mpiexec exit: the lost rank's sentinel
              tells rank 0, which ends the job (``mpi.sentinel``)
``restart``   the supervisor's back-off: 0.25 s, each kill a first restart (``--window 1``;
              the kills are seconds apart)
``launch``    mpiexec and hydra start the ranks, up to rank 0's process creation
``imports``   Python's start and the planner's imports, up to its ``main``
``map``       the map read, inflated and the engine's levels built
``kernels``   numba's cached kernels loaded (``FieldEngine.warm_up``) and the slaves'
              calibration, which waits for theirs
``bind``      the socket bound and the serving line
``goal``      the client's reconnect and its ``set_goal``
``field``     the first round on the slaves, to the first ``get_command`` with a direction

``--netns`` (root): the ranks on P namespace hosts (``scripts/nshosts.py``), one each,
under ``harmonic-supervise --hosts`` asking the launcher, the client on an ipc
endpoint; the last host's rank is killed.  The target there is 10 s.

``--compose``: the compose demo itself (``docker compose up -d``, 2 workers,
``scripts/composelib.py``), its own controller driving; once it steers, a worker's
container is killed (``docker kill``, SIGKILL), and the status is asked inside
planner-head.  Each further kill first starts the last victim again and kills the
other worker, so the new job runs on the one that came back.  ``notice`` there is
rank 0's ping going unanswered (the container is gone, its sentinel with it).  The
target is 10 s.

The JSON has each kill's phases and total, their medians, the target (at most 5 s
on one host, 10 s across namespace hosts) and the machine.  The PNG stacks the
phases of each kill.
"""
from __future__ import annotations

import argparse
import os
import signal
import statistics
import sys
import threading
import time

from benchlib import check_outputs, log, machine_info, rank_workers, write_outputs

from controller.launch import PLANNER_OPTIONS, SERVING, Child, LaunchError, ask_status, tool
from harmonic_mpi import data
from harmonic_mpi.service.client import PlannerClient, PlannerError, PlannerTimeout

PROG = "bench_recovery"
PHASES = ("notice", "restart", "launch", "imports", "map", "kernels", "bind", "goal", "field")
TARGET_S = 5.0                   # one host, warm cache (issue 22)
TARGET_NETNS_S = 10.0            # across namespace hosts, and in compose
START = (1.0, 6.0, 0.0)          # the demo's start and goal (controller/demo.py)
GOAL = (18.0, 3.0)
HZ = 20.0
STEER_TIMEOUT_S = 120.0          # the first job, from a cold numba cache, compiles


def build_parser():
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", required=True, metavar="FILE")
    ap.add_argument("--png", metavar="FILE", help="the phases of each kill, stacked")
    ap.add_argument("--kills", type=int, default=3, metavar="N")
    ap.add_argument("--ranks", type=int, default=3, metavar="P", help="mpiexec -n P (at least 2)")
    ap.add_argument("--map", default=str(data.path(data.DEMO_FLOOR)))
    ap.add_argument("--window", type=int, metavar="W", help="the planner's --window")
    ap.add_argument("--netns", action="store_true",
                    help="the ranks on namespace hosts, one each (root)")
    ap.add_argument("--compose", action="store_true",
                    help="the compose demo, a worker's container killed (a Docker engine)")
    return ap


class Driver(threading.Thread):
    """The controller's side: at HZ, the robot's pose and a get_command; the goal set
    again whenever a reply shows the service has none."""

    def __init__(self, endpoint: str):
        super().__init__(daemon=True)
        self.endpoint, self.stop, self.steered = endpoint, threading.Event(), 0.0
        self.timeouts = self.goals = 0
        self.refused = None              # the planner's first refusal: the run's error

    def run(self):
        with PlannerClient(self.endpoint, timeout=0.25, retries=1) as c:
            while not self.stop.wait(1 / HZ):
                try:
                    c.request("set_robot", x=START[0], y=START[1], theta=START[2])
                    reply = c.request("get_command")
                    if reply.get("goal") is None:
                        c.request("set_goal", x=GOAL[0], y=GOAL[1])
                        self.goals += 1
                    elif reply.get("direction") is not None:
                        self.steered = time.time()
                except PlannerTimeout:
                    self.timeouts += 1
                except PlannerError as e:        # said by the main thread (_wait), not lost here
                    self.refused = f"the planner refused a request: {e}"
                    return


def _status(endpoint: str, timeout: float = 30.0) -> dict:
    with PlannerClient(endpoint, timeout=0.5, retries=1) as c:
        return ask_status(c, timeout)


def _wait(cond, timeout: float, what: str, driver: Driver | None = None):
    end = time.monotonic() + timeout
    while not (got := cond()):
        if driver is not None and driver.refused:
            raise LaunchError(driver.refused)
        if time.monotonic() > end:
            raise LaunchError(f"{what} within {timeout:g} s")
        time.sleep(0.05)
    return got


def phases(killed: float, st: dict) -> dict:
    sup, m = st["supervisor"], st["startup"]
    times = [killed, sup["last_exit"], sup["started"], m["process"], m["main"], m["map"],
             m["warm"], m["serving"], m.get("goal"), m.get("command")]
    if any(t is None for t in times):
        raise LaunchError(f"the new job's status lacks a time: {sup} {m}")
    out = {name: b - a for name, a, b in zip(PHASES, times, times[1:])}
    out["total"] = times[-1] - killed
    return out


class NetnsJob:
    """The supervised job on namespace hosts, as ``Child`` gives the local one."""

    def __init__(self, hosts, argv: list, policy: list):
        import tempfile
        self.hosts, self.dir = hosts, tempfile.mkdtemp(prefix="bench-recovery-")
        self.endpoint = f"ipc://{self.dir}/planner.sock"
        self.proc = hosts.supervised([*argv, "--bind", self.endpoint], policy,
                                     mpiexec=tool("mpiexec"), supervise=tool("harmonic-supervise"))
        self.pid = self.proc.pid
        threading.Thread(target=self.proc.communicate, daemon=True).start()   # drain its pipes

    def stop(self):
        import shutil
        self.proc.terminate()
        try:
            self.proc.wait(30)
        except Exception:
            self.proc.kill()
        shutil.rmtree(self.dir, ignore_errors=True)


def measure(args, hosts=None) -> dict:
    policy = ["--max-restarts", str(args.kills + 1), "--window", "1"]
    planner = [tool("harmonic-planner"), "--map", args.map, *PLANNER_OPTIONS,
               *(["--window", str(args.window)] if args.window else [])]
    if hosts is None:
        job = Child("harmonic-supervise", [tool("harmonic-supervise"), *policy, "--",
                                           tool("mpiexec"), "-n", str(args.ranks), *planner,
                                           "--bind", "tcp://127.0.0.1:0"], prog=PROG)
    else:
        job = NetnsJob(hosts, planner, policy)
    driver = None
    try:
        endpoint = (SERVING.match(job.wait_line(SERVING.match, STEER_TIMEOUT_S)).group(1)
                    if hosts is None else job.endpoint)
        driver = Driver(endpoint)
        driver.start()
        kills = []
        for k in range(1, args.kills + 1):
            _wait(lambda: driver.steered > time.time() - 1.0, STEER_TIMEOUT_S, "no direction", driver)
            victim = _wait(lambda: rank_workers(job.pid).get(args.ranks - 1), 30,
                           "no worker of the last rank")
            killed = time.time()
            os.kill(victim, signal.SIGKILL)
            st = _wait(lambda: (s := _status(endpoint))["supervisor"]["restarts"] == k
                       and "command" in s["startup"] and s, 120, f"restart {k} did not steer", driver)
            kills.append({"victim": victim, "cause": st["supervisor"]["last_cause"],
                          "client_timeouts": driver.timeouts, **phases(killed, st)})
            log(f"{PROG}: kill {k}: {kills[-1]['total']:.2f} s ("
                + ", ".join(f"{p} {kills[-1][p]:.2f}" for p in PHASES) + ")")
    finally:
        if driver is not None:
            driver.stop.set()
            driver.join(5.0)
        job.stop()
    return {**_result(kills, TARGET_S if hosts is None else TARGET_NETNS_S),
            "setup": {"ranks": args.ranks, "map": args.map, "window": args.window,
                      "hosts": None if hosts is None else list(hosts.names),
                      "options": PLANNER_OPTIONS, "client_hz": HZ},
            "machine": machine_info()}


def _result(kills: list, target: float) -> dict:
    med = {p: statistics.median(k[p] for k in kills) for p in (*PHASES, "total")}
    return {"kills": kills, "median": med,
            "targets": {"recovery_s": {"target": target, "median": med["total"],
                                       "max": max(k["total"] for k in kills),
                                       "pass": max(k["total"] for k in kills) <= target}}}


def measure_compose(args) -> dict:
    """The compose demo's own drive, a worker's container killed per kill."""
    from composelib import ComposeError, Project, docker, why_not
    why = why_not()
    if why:
        raise LaunchError(f"--compose: {why}")
    project = Project(f"spottbench{os.getpid()}")
    try:
        got = project.run("up", "-d", "--build", timeout=900)
        if got.returncode != 0:
            raise LaunchError(f"--compose: up -d exited {got.returncode}: {got.stderr[-500:]}")
        workers = project.containers("planner-worker")
        if len(workers) != 2:
            raise LaunchError(f"--compose: expected 2 planner-worker containers, found {len(workers)}")
        kills = []
        for k in range(1, args.kills + 1):
            st = project.wait_status(lambda s: s["supervisor"]["restarts"] == k - 1
                                     and "command" in s["startup"], STEER_TIMEOUT_S, "no command")
            victim = workers[(k - 1) % 2]
            killed = time.time()
            docker("kill", victim)
            st = project.wait_status(lambda s: s["supervisor"]["restarts"] == k
                                     and "command" in s["startup"], 120, f"restart {k} did not steer")
            kills.append({"victim": victim[:12], "cause": st["supervisor"]["last_cause"],
                          "hosts": st["hosts"], **phases(killed, st)})
            log(f"{PROG}: compose kill {k}: {kills[-1]['total']:.2f} s ("
                + ", ".join(f"{p} {kills[-1][p]:.2f}" for p in PHASES) + ")")
            if k < args.kills:
                docker("start", victim)          # back for the next start, after the next kill
        code = project.wait_exit("controller", 300)
        drive = project.summary()
    except ComposeError as e:
        raise LaunchError(f"--compose: {e}") from None
    finally:
        project.down()
    return {**_result(kills, TARGET_NETNS_S),
            "drive": {"exit": code, **{k: drive.get(k) for k in (
                "reached", "collisions", "seconds", "planner_reconnects", "planner_hosts",
                "planner_supervisor")}},
            "setup": {"compose": True, "workers": 2, "client": "the compose controller"},
            "machine": machine_info()}


def draw(result: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    kills = result["kills"]
    fig, ax = plt.subplots(figsize=(9, 1.4 + 0.4 * len(kills)))
    left = [0.0] * len(kills)
    for name in PHASES:
        widths = [k[name] for k in kills]
        ax.barh(range(len(kills)), widths, left=left, label=name)
        left = [a + b for a, b in zip(left, widths)]
    target = result["targets"]["recovery_s"]["target"]
    ax.axvline(target, color="k", ls="--", lw=1)
    ax.set_yticks(range(len(kills)), [f"kill {i + 1}" for i in range(len(kills))])
    ax.set_xlabel("seconds from the SIGKILL")
    setup = result["setup"]
    where = ("compose, a worker's container killed" if setup.get("compose") else
             f"{setup['ranks']} ranks{' on namespace hosts' if setup['hosts'] else ''}")
    ax.set_title(f"recovery from a slave's SIGKILL, {where} "
                 f"(target {target:g} s, dashed)", fontsize=9)
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.kills < 1 or args.ranks < 2:
        print(f"{PROG}: error: --kills must be at least 1 and --ranks at least 2", file=sys.stderr)
        return 1
    check_outputs(PROG, args)
    try:
        if args.compose:
            result = measure_compose(args)
        elif args.netns:
            from nshosts import NsHosts, why_not
            why = why_not(tool("mpiexec"), tool("harmonic-planner"), tool("harmonic-supervise"))
            if why:
                raise LaunchError(f"--netns: {why}")
            with NsHosts(args.ranks) as hosts:
                result = measure(args, hosts)
        else:
            result = measure(args)
    except LaunchError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    return write_outputs(PROG, result, args.json, args.png, lambda p: draw(result, p))


if __name__ == "__main__":
    sys.exit(main())
