"""``$HARMONIC_BALANCE_TRACE=FILE``: each rate window of the dynamic balance, as a
slave logs it, appended to FILE as one JSON line (docs/mpi.md, "Balancing").

The run's JSON has the whole log, but only at its end; this is the balancing as it
happens, for a watcher (``tail -f``) and for the balance tests, which hold a host
once the loop has logged its first windows instead of guessing when that is.  Each
line is one ``write`` in append mode, so the slaves' lines do not interleave."""
from __future__ import annotations

import json
import os

TRACE_ENV = "HARMONIC_BALANCE_TRACE"


def trace_window(t: float, unix: float, sweeps: int, moved: float, cuts: list) -> None:
    path = os.environ.get(TRACE_ENV)
    if not path:
        return
    line = json.dumps({"pid": os.getpid(), "t": round(t, 4), "unix": unix, "sweeps": int(sweeps),
                       "moved": bool(moved), "cuts": [int(c) for c in cuts]}) + "\n"
    try:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, line.encode())
        finally:
            os.close(fd)
    except OSError:             # a trace is a watcher's: the run never stops for it
        pass
