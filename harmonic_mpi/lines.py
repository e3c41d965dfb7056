"""Whole lines on a stream that other processes share (mpiexec's ranks, the demo's
roles on one terminal): a line written in pieces runs into another process's.
``print`` writes the text, then the newline, each at once when Python runs
unbuffered (PYTHONUNBUFFERED=1), and a robot's summary and the link's once came out
as one line in CI, which no reader could parse."""
from __future__ import annotations

import os
import sys


def write_line(text: str, stream=None) -> None:
    """``text`` and its newline in one write to ``stream`` (stdout by default); a
    stream with no file descriptor (a test's StringIO) gets an ordinary write."""
    stream = sys.stdout if stream is None else stream
    stream.flush()
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, ValueError):
        stream.write(text + "\n")
        stream.flush()
        return
    data = (text + "\n").encode(errors="replace")
    while data:
        data = data[os.write(fd, data):]
