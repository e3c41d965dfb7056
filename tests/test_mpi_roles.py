"""The MPI job's dispatch and its last words, without MPI: ``roles.dispatch`` in one
process, the sentinel's line for a killed rank and ``guard.abort``'s, each in one
write and naming the program that runs."""
import json
import os
import re
import signal
import socket
import subprocess
import sys

import pytest

from conftest import ROOT
from harmonic_mpi.errors import UserError
from harmonic_mpi.mpi import guard
from harmonic_mpi.mpi.roles import dispatch


def _no_master(args, master):
    raise AssertionError("one process must not run the master")


def test_one_process_runs_the_local_side(monkeypatch):
    for var in ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "MPI_LOCALNRANKS", "PMIX_SIZE"):
        monkeypatch.delenv(var, raising=False)
    assert dispatch("harmonic-plan", lambda: "ARGS", lambda a: 7 if a == "ARGS" else 0, _no_master) == 7


@pytest.mark.parametrize("prog", ["harmonic-plan", "harmonic-planner"])
@pytest.mark.parametrize("where", ["parse", "local"])
def test_a_user_error_is_one_line_naming_the_program(monkeypatch, capsys, prog, where):
    for var in ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "MPI_LOCALNRANKS", "PMIX_SIZE"):
        monkeypatch.delenv(var, raising=False)

    def fail(*_):
        raise UserError("--tol -1: must be positive")

    parse = fail if where == "parse" else (lambda: None)
    local = fail if where == "local" else (lambda a: 0)
    assert dispatch(prog, parse, local, _no_master) == 1
    assert capsys.readouterr().err == f"{prog}: error: --tol -1: must be positive\n"


# The sentinel's parent in a child process of its own; stderr's writes recorded.
_KILLED = """
import json, os, signal, sys
from harmonic_mpi.mpi import sentinel
writes, real = [], os.write
def write(fd, data):
    if fd == 2:
        writes.append(bytes(data).decode())
    return real(fd, data)
os.write = write
code = sentinel.supervised(lambda: os.kill(os.getpid(), signal.SIGTERM), sys.argv[1])
print(json.dumps({"code": code, "writes": writes}))
"""


@pytest.mark.parametrize("prog", ["harmonic-plan", "harmonic-planner"])
def test_a_killed_rank_is_named_in_one_write_by_the_program_that_runs(prog):
    """Unbuffered (as under the tests' and many launchers' PYTHONUNBUFFERED), print
    wrote the text and the newline apart, and two ranks' lines ran together."""
    env = {**os.environ, "PMI_RANK": "2", "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", _KILLED, prog], capture_output=True, text=True,
                       timeout=60, env=env, cwd=ROOT)
    out = json.loads(r.stdout)
    assert out["code"] == 128 + signal.SIGTERM
    assert len(out["writes"]) == 1, out["writes"]
    line = out["writes"][0]
    assert re.fullmatch(rf"{prog}: error: lost rank 2 \(pid \d+ on {re.escape(socket.gethostname())}\): "
                        r"killed by SIGTERM\n", line), line
    assert r.stderr == line


def test_abort_says_why_in_one_write_naming_the_program(monkeypatch):
    writes, aborted = [], []
    from harmonic_mpi import lines
    monkeypatch.setattr(lines.os, "write", lambda fd, data: writes.append((fd, data)) or len(data))

    class Comm:
        def Abort(self, code):
            aborted.append(code)

    guard.abort(Comm(), "harmonic-planner", "rank 1: lost rank 2 (halo exchange)", code=4)
    assert writes == [(sys.stderr.fileno(), b"harmonic-planner: error: rank 1: lost rank 2 (halo exchange)\n")]
    assert aborted == [4]
