"""Work side by side on threads, where threads can be had: the multigrid set-up's
loops are numba's with the GIL let go, so a core each pays.  A thread that cannot
start (no address space left for its stack, under an RLIMIT_AS such as a batch
system's memory limit: a clean-clone run met it, its multigrid failing over to SOR)
leaves its work to the calling thread, not to the solver's fallback."""
from __future__ import annotations

import threading
from typing import Callable, Sequence


def side_by_side(fn: Callable, items: Sequence, workers: int) -> list:
    """``[fn(item) for item in items]``, on up to ``workers`` threads (the caller's
    among them), each item exactly once; the first exception raised is re-raised."""
    items = list(items)
    if workers <= 1 or len(items) <= 1:
        return [fn(item) for item in items]
    out = [None] * len(items)
    errors = []
    lanes = [list(range(k, len(items), workers)) for k in range(min(workers, len(items)))]

    def run(lane):
        for k in lane:
            if errors:
                return
            try:
                out[k] = fn(items[k])
            except BaseException as e:           # noqa: BLE001 (re-raised below)
                errors.append(e)
                return

    started = []
    for lane in lanes[1:]:
        t = threading.Thread(target=run, args=(lane,), daemon=True)
        try:
            t.start()
        except RuntimeError:                     # "can't start new thread": do it here
            run(lane)
            continue
        started.append(t)
    run(lanes[0])
    for t in started:
        t.join()
    if errors:
        raise errors[0]
    return out
