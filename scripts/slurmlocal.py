"""A one-node Slurm cluster on this machine, for trying and testing the sbatch scripts.

``OneNodeSlurm`` makes a folder of its own: a munge key, a ``slurm.conf`` (the node
is this host, on 127.0.0.1, with ports nobody holds), and starts ``munged``,
``slurmctld`` and ``slurmd`` in the foreground from it, as root.  Nothing outside the
folder is read or changed: its own munge socket, state and spool, so that a Slurm or
munge the machine already runs is left alone.  Every wait is bounded; the daemons
are stopped and the folder removed on leaving.

    python scripts/slurmlocal.py scripts/slurm/plan.sbatch MAP 0 0 255 255

submits a script there (with ``--overcommit``: a laptop has fewer cores than a
job's tasks), waits for it, and prints its output file.  Debian's ``slurmctld``,
``slurmd``, ``slurm-client`` and ``munge`` packages give the commands.
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

COMMANDS = ("munged", "munge", "slurmctld", "slurmd", "sbatch", "sinfo", "scancel")
UP_S = 30.0                 # the daemons and the node up: seconds at most


def why_not() -> str | None:
    """Why a one-node Slurm cannot start here, or None."""
    if os.geteuid() != 0:
        return "a one-node Slurm needs root (its daemons run as root here)"
    missing = [c for c in COMMANDS if not shutil.which(c)]
    if missing:
        return (f"no {', '.join(missing)} on PATH (apt-get install slurmctld slurmd "
                f"slurm-client munge)")
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _conf(folder: Path, node: str, cpus: int) -> str:
    return "\n".join([
        "ClusterName=spottlocal",
        f"SlurmctldHost={node}(127.0.0.1)",
        f"SlurmctldPort={_free_port()}",
        f"SlurmdPort={_free_port()}",
        "SlurmUser=root",
        "SlurmdUser=root",
        "AuthType=auth/munge",
        "CredType=cred/munge",
        f"AuthInfo=socket={folder}/munge.sock",
        f"StateSaveLocation={folder}/state",
        f"SlurmdSpoolDir={folder}/spool",
        f"SlurmctldPidFile={folder}/slurmctld.pid",
        f"SlurmdPidFile={folder}/slurmd.pid",
        f"SlurmctldLogFile={folder}/slurmctld.log",
        f"SlurmdLogFile={folder}/slurmd.log",
        # no cgroups: the test machine's own are the namespace hosts' (scripts/nshosts.py)
        "ProctrackType=proctrack/linuxproc",
        "TaskPlugin=task/none",
        "SelectType=select/cons_tres",
        "SelectTypeParameters=CR_Core",
        "SchedulerType=sched/builtin",
        "MpiDefault=none",
        "JobAcctGatherType=jobacct_gather/none",
        "AccountingStorageType=accounting_storage/none",
        "ReturnToService=2",
        f"NodeName={node} NodeAddr=127.0.0.1 CPUs={cpus} State=UNKNOWN",
        f"PartitionName=local Nodes={node} Default=YES MaxTime=INFINITE State=UP",
        ""])


class OneNodeSlurm:
    def __init__(self, cpus: int | None = None):
        self.cpus = cpus or os.cpu_count() or 1
        self.node = socket.gethostname().split(".")[0]
        self.folder: Path | None = None
        self.procs: list[subprocess.Popen] = []

    @property
    def env(self) -> dict:
        """The environment for Slurm's commands: this cluster's slurm.conf."""
        return {**os.environ, "SLURM_CONF": str(self.folder / "slurm.conf")}

    def __enter__(self) -> OneNodeSlurm:
        why = why_not()
        if why:
            raise RuntimeError(why)
        self.folder = Path(tempfile.mkdtemp(prefix="spott-slurm-"))
        try:
            self._start()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def _start(self):
        f = self.folder
        (f / "state").mkdir()
        (f / "spool").mkdir()
        key = f / "munge.key"
        key.write_bytes(os.urandom(1024))
        key.chmod(0o600)
        (f / "slurm.conf").write_text(_conf(f, self.node, self.cpus))
        self._spawn("munged", ["munged", "-F", "-f", f"--socket={f}/munge.sock", f"--key-file={key}",
                               f"--log-file={f}/munged.log", f"--pid-file={f}/munged.pid",
                               f"--seed-file={f}/munged.seed"])
        self._until(lambda: (f / "munge.sock").exists(), "munged made no socket")
        conf = str(f / "slurm.conf")
        self._spawn("slurmctld", ["slurmctld", "-D", "-f", conf])
        self._spawn("slurmd", ["slurmd", "-D", "-f", conf, "-N", self.node])
        self._until(self._node_idle, f"the node {self.node} was not idle in Slurm")

    def _spawn(self, name: str, argv: list):
        log = open(self.folder / f"{name}.out", "wb")
        self.procs.append(subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                                           start_new_session=True))
        log.close()

    def _node_idle(self) -> bool:
        got = subprocess.run(["sinfo", "-h", "-N", "-o", "%T"], capture_output=True, text=True,
                             env=self.env, timeout=10)
        return got.returncode == 0 and got.stdout.strip() == "idle"

    def _until(self, ready, what: str):
        deadline = time.monotonic() + UP_S
        while time.monotonic() < deadline:
            dead = [p.args[0] for p in self.procs if p.poll() is not None]
            if dead:
                raise RuntimeError(f"{dead[0]} exited at start: {self.log(dead[0])}")
            if ready():
                return
            time.sleep(0.2)
        raise RuntimeError(f"{what} within {UP_S:g} s: {self.log('slurmctld')}")

    def log(self, name: str) -> str:
        """The last lines a daemon wrote (its .out, then its own log)."""
        text = ""
        for path in (self.folder / f"{name}.out", self.folder / f"{name}.log"):
            if path.exists():
                text += path.read_text(errors="replace")
        return " | ".join(text.strip().splitlines()[-5:])

    def sbatch(self, script, *args, options=(), cwd=None, timeout: float = 300.0) -> tuple[int, str]:
        """Submit ``script`` with ``args`` and wait for it: (its exit status, its id).
        A job still running after ``timeout`` s is cancelled, and that is an error."""
        argv = ["sbatch", "--wait", "--parsable", *map(str, options), str(script), *map(str, args)]
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=self.env, cwd=cwd)
        try:
            out, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            subprocess.run(["scancel", "--user", "root"], env=self.env, timeout=10)
            proc.kill()
            proc.communicate()
            raise RuntimeError(f"{Path(script).name}: not done within {timeout:g} s") from None
        job = out.strip().split(";")[0]
        if not job:
            raise RuntimeError(f"sbatch refused {Path(script).name}: {err.strip()}")
        return proc.returncode, job

    def __exit__(self, *exc):
        if self.folder and (self.folder / "slurm.conf").exists():
            subprocess.run(["scancel", "--user", "root"], env=self.env, capture_output=True, timeout=10)
        for p in reversed(self.procs):       # slurmd, slurmctld, then munged
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        self.procs = []
        if self.folder:
            shutil.rmtree(self.folder, ignore_errors=True)
        return False


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="slurmlocal", description=__doc__.split("\n\n")[0])
    ap.add_argument("script", help="an sbatch script")
    ap.add_argument("args", nargs=argparse.REMAINDER, help="the script's arguments")
    a = ap.parse_args(argv)
    try:
        with OneNodeSlurm() as slurm:
            rc, job = slurm.sbatch(a.script, *a.args, options=["--overcommit"], cwd=os.getcwd())
            for out in sorted(Path.cwd().glob(f"*-{job}.*")):
                print(f"== {out.name}", flush=True)
                sys.stdout.write(out.read_text(errors="replace"))
            return rc
    except (RuntimeError, OSError, subprocess.SubprocessError) as exc:
        print(f"slurmlocal: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
