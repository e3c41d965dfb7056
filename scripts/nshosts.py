"""Hosts made of Linux network namespaces, for multi-host tests and benchmarks: each
host its own namespace, hostname and address on a bridge, and its own cgroup in the
v1 ``cpu`` controller (``cpu.cfs_quota_us``) or v2 (``cpu.max``), so that a test
can hold one host's ranks to a share of a core, change it mid-run and lift it.
mpiexec reaches the hosts through ``netns_launcher.sh`` (an ssh stand-in), which
puts each host's processes in that host's cgroup.  ``ip netns exec`` mounts a
fresh /sys, without /sys/fs/cgroup, so the cpu hierarchy is mounted a second time
under /run for the launcher to see.  Everything made here is removed on exit
(cgroups, that mount, namespaces); addresses exist only inside these namespaces.

    with NsHosts(3) as hosts:
        hosts.limit(hosts.names[2], 0.5)
        proc = hosts.job(3, ["harmonic-plan", ...])
"""
from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAUNCHER = ROOT / "scripts" / "netns_launcher.sh"
CGROUP_V1 = Path("/sys/fs/cgroup/cpu")
CGROUP_V2 = Path("/sys/fs/cgroup")
# short CFS periods: a held host runs in slices of a few ms, not 100 (a slice longer
# than a sweep paces the whole job to one sweep a period); the kernel's least quota is 1 ms
PERIOD_US = 4_000
# The hosts' parent group's weight against each task outside it: 8 busy tasks' worth.
# More (32) starved the processes outside, the test's own and the engine's among them.
WEIGHT_V1 = 8 * 1024               # cpu.shares (default 1024)
WEIGHT_V2 = 8 * 100                # cpu.weight (default 100)


def _sh(*cmd, check=True):
    return subprocess.run(list(map(str, cmd)), capture_output=True, text=True, check=check, timeout=30)


def _cgroup_root() -> Path | None:
    if (CGROUP_V1 / "cpu.cfs_quota_us").exists():
        return CGROUP_V1
    if (CGROUP_V2 / "cgroup.controllers").exists() and \
            "cpu" in (CGROUP_V2 / "cgroup.controllers").read_text().split():
        return CGROUP_V2
    return None


def why_not(mpiexec: str | None, *commands: str | None) -> str:
    """Why namespace hosts with CPU limits cannot be made here ('' if they can)."""
    if os.geteuid() != 0:
        return "needs root to make network namespaces and cgroups"
    if not shutil.which("ip") or not shutil.which("unshare"):
        return "needs the ip and unshare commands"
    if not mpiexec or not all(commands):
        return "needs mpiexec and the installed commands"
    if _cgroup_root() is None:
        return "needs the cgroup cpu controller (v1 cpu.cfs_quota_us or v2 cpu.max)"
    probe = f"hpprobe{os.getpid()}"
    if _sh("ip", "netns", "add", probe, check=False).returncode:
        return "ip netns add failed here"
    _sh("ip", "netns", "del", probe, check=False)
    return ""


class NsHosts:
    """``n`` hosts h1..hn (namespaces named with this process's id) on a bridge that
    lives in a namespace of its own, each with a cgroup of its own."""

    def __init__(self, n: int, tag: str | None = None):
        self.tag = tag or f"hp{os.getpid() % 100000}"
        self.names = [f"{self.tag}h{i}" for i in range(1, n + 1)]
        self.bridge = f"{self.tag}br"
        self.made: list = []
        self.cgroup = None                     # the parent cgroup of the hosts' cgroups
        self.mount = None                      # the cpu hierarchy, mounted again under /run
        self.v1 = True

    def __enter__(self):
        try:
            self._make()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc):
        self.close()

    def _make(self):
        net = 10 + os.getpid() % 240
        for ns in [self.bridge] + self.names:
            # A name taken already was left by a process that had this id and died
            # before its close: no live process can hold a name with our id in it.
            _sh("ip", "netns", "del", ns, check=False)
            _sh("ip", "netns", "add", ns)
            self.made.append(ns)
        _sh("ip", "-n", self.bridge, "link", "add", "br0", "type", "bridge")
        _sh("ip", "-n", self.bridge, "link", "set", "br0", "up")
        for i, ns in enumerate(self.names, start=1):
            veth = f"v{self.tag}{i}"
            _sh("ip", "link", "add", veth, "type", "veth", "peer", "name", "eth0", "netns", ns)
            _sh("ip", "link", "set", veth, "netns", self.bridge)
            _sh("ip", "-n", self.bridge, "link", "set", veth, "master", "br0", "up")
            _sh("ip", "-n", ns, "addr", "add", f"10.212.{net}.{i}/24", "dev", "eth0")
            _sh("ip", "-n", ns, "link", "set", "eth0", "up")
            _sh("ip", "-n", ns, "link", "set", "lo", "up")
        root = _cgroup_root()
        self.v1 = root == CGROUP_V1
        self.mount = Path(f"/run/{self.tag}-cpu")
        if self.mount.is_mount():
            _sh("umount", self.mount, check=False)
        self.mount.mkdir(exist_ok=True)
        _sh("mount", "-t", "cgroup", "-o", "cpu", "none", self.mount) if self.v1 else \
            _sh("mount", "-t", "cgroup2", "none", self.mount)
        self.cgroup = self.mount / self.tag
        # The cpu hierarchy outlives every process: a group of this name was left by an
        # earlier process with our id (a CI machine met one), so clear it, not fail on it.
        if self.cgroup.exists():
            for cg in sorted(self.cgroup.iterdir()) + [self.cgroup]:
                if cg.is_dir() and not _remove_group(cg, self.mount):
                    raise RuntimeError(f"{cg} is left from an earlier run and cannot be removed")
        self.cgroup.mkdir()
        # The hosts' parent group weighs as one task against each busy task outside it:
        # at the default weight, two busy loops (or another test's MPI job) beside it left
        # the three hosts together under half a core, and a host that was not held
        # looked as slow as the held one.  A high weight gives the hosts the cores they
        # ask for first, so that only a host's own limit makes it slow.
        if self.v1:
            (self.cgroup / "cpu.shares").write_text(str(WEIGHT_V1))
        else:
            (self.cgroup / "cpu.weight").write_text(str(WEIGHT_V2))
            (self.cgroup / "cgroup.subtree_control").write_text("+cpu")
        for ns in self.names:
            (self.cgroup / ns).mkdir()

    def limit(self, host: str, share: float | None):
        """Hold ``host``'s processes to ``share`` of one core (None: no limit)."""
        cg = self.cgroup / host
        if self.v1:
            (cg / "cpu.cfs_period_us").write_text(str(PERIOD_US))
            (cg / "cpu.cfs_quota_us").write_text("-1" if share is None else
                                                 str(max(1000, int(share * PERIOD_US))))
        else:
            (cg / "cpu.max").write_text(f"max {PERIOD_US}" if share is None else
                                        f"{max(1000, int(share * PERIOD_US))} {PERIOD_US}")

    def down(self, host: str) -> list:
        """The host lost: its network down (the launcher then finds it unreachable, as
        ssh would) and every process on it killed (SIGKILL).  The pids killed."""
        _sh("ip", "-n", host, "link", "set", "eth0", "down")
        return self.kill(host)

    def kill(self, host: str) -> list:
        """Every process on ``host`` killed (SIGKILL); its network stays up.  The pids."""
        pids = [int(p) for p in _sh("ip", "netns", "pids", host).stdout.split()]
        for pid in pids:
            try:
                os.kill(pid, 9)
            except ProcessLookupError:
                pass
        return pids

    def up(self, host: str):
        """The host back: its network up again."""
        _sh("ip", "-n", host, "link", "set", "eth0", "up")

    def supervised(self, argv: list, options=(), mpiexec: str = "mpiexec",
                   supervise: str = "harmonic-supervise", env=None) -> subprocess.Popen:
        """``harmonic-supervise --hosts`` (all of them, asked through the launcher)
        running mpiexec on the first host with one rank on each host that answers."""
        inner = " ".join([supervise, "--hosts", ",".join(self.names), "--probe-exec",
                          str(LAUNCHER), *map(str, options), "--", mpiexec, "-launcher", "ssh",
                          "-launcher-exec", str(LAUNCHER), "-hosts", "{hosts}", "-iface", "eth0",
                          "-n", "{n}"] + [str(a) for a in argv])
        return subprocess.Popen(["ip", "netns", "exec", self.names[0], "unshare", "--uts", "sh",
                                 "-c", f"hostname {self.names[0]}; exec {inner}"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=self.env(env))

    def env(self, base=None) -> dict:
        """The environment mpiexec needs: the launcher puts each host's processes in
        ``$NETNS_CGROUP/<host>``."""
        return dict(base if base is not None else os.environ, NETNS_CGROUP=str(self.cgroup))

    def command(self, n: int, argv: list, mpiexec: str = "mpiexec") -> list:
        """mpiexec started on the first host, ranks placed round-robin over all."""
        inner = " ".join([mpiexec, "-launcher", "ssh", "-launcher-exec", str(LAUNCHER),
                          "-hosts", ",".join(self.names), "-iface", "eth0", "-n", str(n)]
                         + [str(a) for a in argv])
        return ["ip", "netns", "exec", self.names[0], "unshare", "--uts", "sh", "-c",
                f"hostname {self.names[0]}; {inner}"]

    def job(self, n: int, argv: list, mpiexec: str = "mpiexec", timeout: float = 300, env=None):
        return subprocess.run(self.command(n, argv, mpiexec), capture_output=True, text=True,
                              timeout=timeout, env=self.env(env))

    def start(self, n: int, argv: list, mpiexec: str = "mpiexec", env=None) -> subprocess.Popen:
        return subprocess.Popen(self.command(n, argv, mpiexec), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=self.env(env))

    def close(self):
        for ns in self.made:
            _sh("ip", "netns", "del", ns, check=False)
        self.made = []
        if self.cgroup is not None and self.cgroup.exists():
            for cg in [self.cgroup / ns for ns in self.names] + [self.cgroup]:
                _remove_group(cg, self.mount)
        self.cgroup = None
        if self.mount is not None:
            _sh("umount", self.mount, check=False)
            try:
                self.mount.rmdir()
            except OSError:
                pass
            self.mount = None


def _remove_group(cg: Path, root: Path, wait: float = 10.0) -> bool:
    """Empty ``cg`` and remove it; True once it is gone.  A task that is still exiting
    (or a launcher that is still placing one) keeps the group busy for a moment, and a
    single try left groups behind that a later process with the same id then met."""
    deadline = time.monotonic() + wait
    while cg.exists():
        _move_out(cg, root)
        try:
            cg.rmdir()
        except OSError:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.05)
    return True


def _move_out(cg: Path, root: Path):
    """Put any process still in ``cg`` back in the root cgroup, so it can be removed."""
    procs = cg / "cgroup.procs"
    if not procs.exists():
        return
    for pid in procs.read_text().split():
        try:
            (root / "cgroup.procs").write_text(pid)
        except OSError:
            pass                         # gone already
