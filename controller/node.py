"""``spott-node ROLE``: one host's part of the SPOTT loop, configured by environment
variables (``ENV``): a docker-compose service (docker-compose.yml), or a network
namespace host (scripts/netns_demo.sh).

    spott-node planner-head | planner-worker | robot | radio-link | controller
    spott-node health ROLE      exit 0 when ROLE is serving on this host

planner-head makes the keys at start-up in $SPOTT_KEYS, a folder every host shares
(a volume): the ssh key pair that mpiexec uses to reach the workers, the CURVE
certificates of the planner and of the controller, and the radio key; the file
READY appears once all are in place, and the other roles wait for it.  It then
finds the workers ($SPOTT_WORKERS: a DNS name that resolves to every worker, or a
comma list of hosts) and runs ``mpiexec -n 1+W harmonic-planner`` with rank 0 on
this host, under the planner job's supervisor: a lost worker makes it start the
job again on the workers that answer.  Every other role ends by exec'ing its
program, so signals reach it.
"""
from __future__ import annotations

import os
import shutil
import signal
import socket
import sys
import tempfile
import time
from pathlib import Path

from harmonic_mpi import data

from .launch import PLANNER_OPTIONS     # the same planner as spott-demo's

PROG = "spott-node"
ROLES = ("planner-head", "planner-worker", "robot", "radio-link", "controller")
PORTS = {"planner": (5555, "tcp"), "ssh": (22, "tcp"), "robot": (7000, "udp"),
         "link": (7001, "udp")}
ROLE_PORTS = {"planner-head": ["planner"], "planner-worker": ["ssh"], "robot": ["robot"],
              "radio-link": ["link"], "controller": []}
ENV = {
    "SPOTT_KEYS": ("/keys", "folder shared by every host; planner-head makes the keys in it"),
    "SPOTT_MAP": ("", "the a-priori map (planner and controller); empty: the bundled demo "
                      "floor, harmonic_mpi/data/spott_office.yaml"),
    "SPOTT_WORLD": ("", "the robot's world; empty: the bundled "
                        "harmonic_mpi/data/spott_office_world.yaml"),
    "SPOTT_START": ("1 6 0", "the robot's start pose: x y theta (m, m, rad)"),
    "SPOTT_GOAL": ("18 3", "the goal: x y (m)"),
    "SPOTT_WORKERS": ("planner-worker", "a DNS name resolving to every worker, or a comma "
                                        "list of hosts"),
    "SPOTT_MIN_WORKERS": ("1", "planner-head waits for at least this many workers"),
    "SPOTT_WAIT": ("120", "seconds a role waits for the keys or its peers"),
    "SPOTT_PLANNER": ("planner-head", "host of the planner service"),
    "SPOTT_ROBOT": ("robot", "host of the robot"),
    "SPOTT_LINK": ("radio-link", "host of the radio link"),
    "SPOTT_LOSS": ("0", "radio link loss probability"),
    "SPOTT_LATENCY": ("0.005", "radio link one-way latency (s)"),
    "SPOTT_TIMEOUT": ("180", "the controller gives up after this many seconds"),
    "SPOTT_LAUNCHER": ("ssh", "mpiexec's launcher"),
    "SPOTT_LAUNCHER_EXEC": ("", "the launcher's program (empty: the launcher itself)"),
    "SPOTT_IFACE": ("", "network interface for MPI traffic (empty: mpiexec's choice)"),
    "SPOTT_JSON": ("", "the controller's JSON log (empty: none)"),
}
BUNDLED = {"SPOTT_MAP": data.DEMO_FLOOR, "SPOTT_WORLD": data.DEMO_WORLD}
CLIENT = "controller"                  # the CURVE client certificate's name


class NodeError(Exception):
    pass


def env(name: str) -> str:
    return os.environ.get(name, ENV[name][0])


def map_file(name: str) -> str:
    """SPOTT_MAP or SPOTT_WORLD: the file it names, else the bundled one, so that a
    role runs from any folder."""
    return env(name) or str(data.path(BUNDLED[name]))


def _numbers(name: str, count: int) -> list:
    parts = env(name).split()
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != count:
        raise NodeError(f"{name}={env(name)!r}: expected {count} numbers")
    return values


def _seconds(name: str) -> float:
    try:
        value = float(env(name))
    except ValueError:
        value = -1.0
    if not value > 0:
        raise NodeError(f"{name}={env(name)!r}: expected a positive number of seconds")
    return value


# -- keys ------------------------------------------------------------------------------

def keys() -> Path:
    return Path(env("SPOTT_KEYS"))


def make_keys(ssh: bool):
    """Make the keys in $SPOTT_KEYS unless READY says they are there (a volume kept
    from an earlier run); the folder is filled first and READY written last."""
    import zmq.auth

    from harmonic_mpi.radio import write_new_key
    d = keys()
    if (d / "READY").exists():
        return
    d.mkdir(parents=True, exist_ok=True)
    curve = d / "curve"
    (curve / "clients").mkdir(parents=True, exist_ok=True)
    zmq.auth.create_certificates(curve, "server")
    with tempfile.TemporaryDirectory() as tmp:
        public, _ = zmq.auth.create_certificates(tmp, CLIENT)
        shutil.copy(public, curve / "clients" / f"{CLIENT}.key")
        shutil.copy(Path(tmp) / f"{CLIENT}.key_secret", curve / f"{CLIENT}.key_secret")
    (d / "radio.key").unlink(missing_ok=True)        # a run that stopped before READY
    write_new_key(d / "radio.key")
    if ssh:
        (d / "ssh").mkdir(exist_ok=True)
        ident = d / "ssh" / "id_ed25519"
        for f in (ident, ident.with_suffix(".pub")):
            f.unlink(missing_ok=True)
        _run(["ssh-keygen", "-q", "-t", "ed25519", "-N", "", "-f", str(ident)])
    (d / "READY").write_text("keys made by planner-head\n")


def wait_keys():
    deadline = time.monotonic() + _seconds("SPOTT_WAIT")
    while not (keys() / "READY").exists():
        if time.monotonic() > deadline:
            raise NodeError(f"no keys in {keys()} after {env('SPOTT_WAIT')} s "
                            "(planner-head makes them)")
        time.sleep(0.2)


def _run(argv):
    import subprocess
    try:
        r = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as e:
        raise NodeError(f"{argv[0]}: {e}") from None
    if r.returncode:
        raise NodeError(f"{' '.join(argv)}: {r.stderr.strip() or r.returncode}")


def _exec(argv):
    """Become the role's program (flushing what we said first)."""
    print(f"{PROG}: exec {' '.join(argv)}", file=sys.stderr, flush=True)
    sys.stdout.flush()
    try:
        os.execvp(argv[0], argv)
    except OSError as e:
        raise NodeError(f"{argv[0]}: {e.strerror}") from None


# -- the planner -----------------------------------------------------------------------

def _uses_ssh() -> bool:
    return env("SPOTT_LAUNCHER") == "ssh" and not env("SPOTT_LAUNCHER_EXEC")


def _reachable(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=1.0):
            return True
    except OSError:
        return False


def find_workers() -> list:
    """The worker hosts.  A comma list is taken as it is.  One name is resolved to
    all its addresses (docker's DNS gives one per replica), waiting until at least
    $SPOTT_MIN_WORKERS answer on the ssh port, then once more a moment later for
    replicas that started late."""
    given = [h.strip() for h in env("SPOTT_WORKERS").split(",") if h.strip()]
    if len(given) != 1 or not _uses_ssh():
        return given
    least = _min_workers()
    deadline, found = time.monotonic() + _seconds("SPOTT_WAIT"), []
    while True:
        found = [a for a in _addresses(given[0]) if _reachable(a, PORTS["ssh"][0])]
        if len(found) >= least:
            time.sleep(2.0)
            again = [a for a in _addresses(given[0]) if _reachable(a, PORTS["ssh"][0])]
            return sorted(set(found) | set(again))
        if time.monotonic() > deadline:
            raise NodeError(f"{len(found)} of {least} workers {given[0]!r} answer on "
                            f"port {PORTS['ssh'][0]} after {env('SPOTT_WAIT')} s")
        time.sleep(0.5)


def _min_workers() -> int:
    try:
        least = int(env("SPOTT_MIN_WORKERS"))
    except ValueError:
        least = 0
    if least < 1:
        raise NodeError(f"SPOTT_MIN_WORKERS={env('SPOTT_MIN_WORKERS')!r}: expected an integer >= 1")
    return least


def _addresses(name: str) -> list:
    try:
        infos = socket.getaddrinfo(name, None, socket.AF_INET, socket.SOCK_STREAM)
    except socket.gaierror:
        return []
    return sorted({i[4][0] for i in infos})


def _ssh_config():
    """mpiexec runs ``ssh HOST ...``: the shared key, and hosts unknown until now."""
    home = Path.home() / ".ssh"
    home.mkdir(mode=0o700, exist_ok=True)
    (home / "config").write_text(
        "Host *\n"
        f"    IdentityFile {keys() / 'ssh' / 'id_ed25519'}\n"
        "    StrictHostKeyChecking no\n"
        "    UserKnownHostsFile /dev/null\n"
        "    LogLevel ERROR\n")


def planner_argv(workers: list) -> list:
    """mpiexec with rank 0 here and one slave on each worker."""
    launcher = ["-launcher", env("SPOTT_LAUNCHER")]
    if env("SPOTT_LAUNCHER_EXEC"):
        launcher += ["-launcher-exec", env("SPOTT_LAUNCHER_EXEC")]
    iface = ["-iface", env("SPOTT_IFACE")] if env("SPOTT_IFACE") else []
    port = PORTS["planner"][0]
    return ["mpiexec", *launcher, "-hosts", ",".join([socket.gethostname()] + workers), *iface,
            "-n", str(1 + len(workers)), "harmonic-planner", "--bind", f"tcp://*:{port}",
            "--curve-dir", str(keys() / "curve"), "--map", map_file("SPOTT_MAP"), *PLANNER_OPTIONS]


def planner_head():
    _min_workers(), _seconds("SPOTT_WAIT")         # bad settings: say so before making anything
    make_keys(ssh=_uses_ssh())
    if _uses_ssh():
        _ssh_config()
    workers = find_workers()
    if not workers:
        raise NodeError("SPOTT_WORKERS is empty: the planner needs at least one worker")
    print(f"{PROG}: planner-head on {socket.gethostname()}, workers {', '.join(workers)}",
          file=sys.stderr, flush=True)
    # Supervised: a lost worker (a killed or stopped container, a host gone) ends the MPI
    # job, and it starts again at once on the workers that answer; one that comes back
    # joins at the next restart (docs/service.md, "The supervisor").
    # The workers are asked while the job runs too: one gone whole can leave MPI
    # waiting for minutes (a slave's set-up) with no word of it.
    from harmonic_mpi.service.supervisor import HOST_WATCH_S, HostPool, Policy, Supervisor
    pool = HostPool(_worker_names(workers), _worker_probe(), least=_min_workers())
    sup = Supervisor(planner_argv, Policy(), f"{PROG}: planner-head", pool=pool,
                     watch_s=HOST_WATCH_S)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, sup.stop)
    return sup.run()


def _worker_names(first: list):
    """The workers to ask before each start: a DNS name's addresses anew each time
    (docker gives a replica that comes back a new one), or the comma list."""
    given = [h.strip() for h in env("SPOTT_WORKERS").split(",") if h.strip()]
    if len(given) == 1 and _uses_ssh():
        return lambda: _addresses(given[0])
    return list(first)


def _worker_probe():
    """How a worker is asked whether it answers: sshd's port, or mpiexec's own
    launcher program asked to do nothing (an ssh stand-in, as netns_demo.sh uses)."""
    from harmonic_mpi.service.supervisor import exec_probe, tcp_probe
    if env("SPOTT_LAUNCHER_EXEC"):
        return exec_probe([env("SPOTT_LAUNCHER_EXEC")])
    if env("SPOTT_LAUNCHER") == "ssh":
        return tcp_probe(PORTS["ssh"][0])
    return lambda host: True                 # another launcher: mpiexec finds out itself


def planner_worker():
    """sshd with the head's key: mpiexec starts the slave ranks here."""
    wait_keys()
    home = Path.home() / ".ssh"
    home.mkdir(mode=0o700, exist_ok=True)
    auth = home / "authorized_keys"
    auth.write_text((keys() / "ssh" / "id_ed25519.pub").read_text())
    auth.chmod(0o600)
    _run(["ssh-keygen", "-A"])
    Path("/run/sshd").mkdir(parents=True, exist_ok=True)
    _exec([shutil.which("sshd") or "/usr/sbin/sshd", "-D", "-e"])


# -- the robot, the link, the controller -----------------------------------------------

def _addr(host_var: str, port_name: str) -> str:
    return f"{env(host_var)}:{PORTS[port_name][0]}"


def robot():
    wait_keys()
    x, y, theta = _numbers("SPOTT_START", 3)
    _exec(["sim-robot", "--world", map_file("SPOTT_WORLD"), "--bind", f"0.0.0.0:{PORTS['robot'][0]}",
           "--start", repr(x), repr(y), repr(theta), "--key-file", str(keys() / "radio.key")])


def radio_link():
    wait_keys()
    _exec(["radio-link", "--listen", f"0.0.0.0:{PORTS['link'][0]}",
           "--robot", _addr("SPOTT_ROBOT", "robot"), "--loss", env("SPOTT_LOSS"),
           "--latency", env("SPOTT_LATENCY"), "--seed", "0"])


def controller():
    wait_keys()
    gx, gy = _numbers("SPOTT_GOAL", 2)
    curve = keys() / "curve"
    argv = ["spott-controller", "--planner", f"tcp://{_addr('SPOTT_PLANNER', 'planner')}",
            "--robot", _addr("SPOTT_LINK", "link"), "--map", map_file("SPOTT_MAP"),
            "--goal", repr(gx), repr(gy), "--key-file", str(keys() / "radio.key"),
            "--curve-server-key", str(curve / "server.key"),
            "--curve-client-key", str(curve / f"{CLIENT}.key_secret"),
            "--timeout", str(_seconds("SPOTT_TIMEOUT"))]
    if env("SPOTT_JSON"):
        argv += ["--json", env("SPOTT_JSON")]
    _exec(argv)


# -- health ----------------------------------------------------------------------------

def _udp_bound(port: int) -> bool:
    """A socket of this host is bound to the UDP port (from /proc: asking the robot
    itself would make it send its telemetry to the asker)."""
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        if any(int(line.split()[1].rsplit(":", 1)[1], 16) == port for line in lines):
            return True
    return False


def planner_client(timeout: float, retries: int):
    """A CURVE client of the planner on this host (planner-head), with the keys the
    head made: for the health check, and for a look at the job from inside it."""
    from harmonic_mpi.service.client import Curve, PlannerClient
    curve = keys() / "curve"
    c = Curve.from_files(curve / "server.key", curve / f"{CLIENT}.key_secret")
    return PlannerClient(f"tcp://127.0.0.1:{PORTS['planner'][0]}", timeout=timeout,
                         retries=retries, curve=c)


def _planner_answers() -> bool:
    from harmonic_mpi.service.client import ClientError
    try:
        with planner_client(timeout=1.0, retries=1) as client:
            client.request("status")
        return True
    except (ClientError, OSError, ValueError):
        return False


def healthy(role: str) -> bool:
    if role == "planner-head":
        return _planner_answers()
    if role == "planner-worker":
        return _reachable("127.0.0.1", PORTS["ssh"][0])
    if role in ("robot", "radio-link"):
        return _udp_bound(PORTS["robot" if role == "robot" else "link"][0])
    return True                                  # the controller serves nothing


# what each role runs (behaviours.ACTIONS are the controller's actions)
ROLE_RUNNERS = {"planner-head": planner_head, "planner-worker": planner_worker, "robot": robot,
                "radio-link": radio_link, "controller": controller}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    usage = f"usage: {PROG} ROLE | {PROG} health ROLE, ROLE one of {', '.join(ROLES)}"
    if argv in (["-h"], ["--help"]):
        print(usage + "\n\nenvironment:\n" + "\n".join(f"  {k} (default {v[0]!r}): {v[1]}"
                                                       for k, v in ENV.items()))
        return 0
    check = argv[:1] == ["health"]
    role = argv[1:] if check else argv
    if len(role) != 1 or role[0] not in ROLES:
        print(f"{PROG}: error: {usage}", file=sys.stderr)
        return 1
    if check:
        return 0 if healthy(role[0]) else 1
    try:
        # a role execs its program, so this returns only for planner-head (its supervisor)
        return ROLE_RUNNERS[role[0]]() or 0
    except NodeError as e:
        print(f"{PROG}: error: {role[0]}: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
