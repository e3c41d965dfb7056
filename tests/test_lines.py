"""Whole lines from processes that share one stream (harmonic_mpi.lines)."""
import io
import json
import os
import subprocess
import sys

WRITER = """
import json, sys
from harmonic_mpi.lines import write_line
for k in range(int(sys.argv[2])):
    write_line(json.dumps({"who": sys.argv[1], "k": k, "pad": "x" * 400}))
"""


def test_lines_of_processes_sharing_a_pipe_never_run_into_each_other():
    """Unbuffered (as the demo's roles run), ``print`` writes the text and the newline
    apart, and two summaries once came out as one line; ``write_line`` writes both at
    once, so every line read back is one whole record."""
    n = 2000
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    r, w = os.pipe()
    procs = [subprocess.Popen([sys.executable, "-c", WRITER, who, str(n)], stdout=w, env=env)
             for who in ("robot", "link")]
    os.close(w)
    with os.fdopen(r) as f:
        lines = f.read().splitlines()
    assert [p.wait(timeout=60) for p in procs] == [0, 0]
    records = [json.loads(line) for line in lines]
    for who in ("robot", "link"):
        assert [x["k"] for x in records if x["who"] == who] == list(range(n))


def test_a_stream_without_a_descriptor_gets_an_ordinary_write():
    from harmonic_mpi.lines import write_line
    out = io.StringIO()
    write_line('{"a": 1}', out)
    write_line("two", out)
    assert out.getvalue() == '{"a": 1}\ntwo\n'
