"""When this process's start-up steps happened, as unix seconds: ``status.startup``.

The recovery benchmark (``scripts/bench_recovery.py``) lays them beside the
supervisor's times (the lost job's exit, the new job's start) to split a recovery
into its phases: where the seconds between a slave's SIGKILL and the new job's
first command go.  The first mark is the process's own creation, from the
kernel, so that the interpreter's start and the imports count too."""
from __future__ import annotations

import os
import time

_MARKS: dict = {}


def process_start() -> float | None:
    """This process's creation (unix seconds, to the kernel's tick), or None off Linux."""
    try:
        with open("/proc/self/stat") as f:
            ticks = int(f.read().rsplit(")", 1)[1].split()[19])   # field 22, starttime
        since_boot = time.clock_gettime(time.CLOCK_BOOTTIME)
        return time.time() - (since_boot - ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError, AttributeError):
        return None


def mark(name: str) -> None:
    """The first time ``name`` happened (later marks of the same name are ignored)."""
    _MARKS.setdefault(name, time.time())


def marks() -> dict:
    """{"process": creation, then each mark in the order made}."""
    return {"process": process_start(), **_MARKS}
