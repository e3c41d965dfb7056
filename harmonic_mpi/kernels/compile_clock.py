"""Seconds numba spends compiling kernels inside a block. In a fresh install (no
kernel cache yet) the first solve compiles for seconds and then runs for milliseconds:
harmonic-plan reports the two apart (``compile_seconds`` beside ``solve_seconds``)."""
from __future__ import annotations

import contextlib


class CompileClock:
    seconds = 0.0


@contextlib.contextmanager
def compile_clock():
    """``with compile_clock() as c: ...``; then ``c.seconds`` is the compile time."""
    from numba.core import event            # numba only where a kernel may compile
    clock = CompileClock()
    with event.install_recorder("numba:compile") as rec:
        yield clock
    depth, start = 0, 0.0
    for stamp, ev in rec.buffer:            # a kernel compiles its callees inside: count once
        if ev.is_start:
            depth += 1
            if depth == 1:
                start = stamp
        elif depth > 0:
            depth -= 1
            if depth == 0:
                clock.seconds += stamp - start
