"""bench_solvers' ``copy_bandwidth`` and ``kernel`` sections: the single-thread copy
bandwidth that sets the roofline, and the Mcell/s of the numba and numpy kernels on
open n x n rooms against it."""
from __future__ import annotations

import math
import statistics
import time

import numpy as np

from benchlib import log

KERNEL_SIZES = [35, 64, 128, 256, 512, 1024, 2048, 4096]
KERNEL_TARGET_N = 2048
KERNEL_TARGET_FRACTION = 0.6
KERNEL_TARGET_SPEEDUP = 10.0
KERNEL_POINT_SECONDS = 0.3          # per timed kernel and grid size


# ---------------------------------------------------------------------------- machine

def _copy_gbps(n: int, repeats: int) -> dict:
    src = np.ones(n)            # written, so no shared zero pages
    dst = np.empty(n)
    np.copyto(dst, src)         # fault dst in
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        np.copyto(dst, src)
        times.append(time.perf_counter() - t0)
    best = min(times)
    return {"GBps": n * 16 / best / 1e9, "elements": n, "array_MB": n * 8 / 1e6,
            "best_seconds": best, "median_seconds": statistics.median(times)}


def copy_bandwidth(repeats: int = 7) -> dict:
    """Copy bandwidth with arrays beyond the last-level cache (this VM reports a
    480 MiB L3, so 2 x 512 MB) and, beside it, with 2 x 134 MB that may sit in it.
    The roofline uses the larger arrays: memory, not cache."""
    dram = _copy_gbps(64 * 1024 * 1024, repeats)
    l3 = _copy_gbps(2048 * 2048 * 4, repeats)
    return {"GBps": dram["GBps"], "beyond_cache": dram, "cache_sized": l3,
            "bytes_per_element": 16, "repeats": repeats,
            "method": "np.copyto(dst, src), single thread, best of repeats, "
                      "16 B per element (read + write, STREAM convention)"}


# ---------------------------------------------------------------------------- kernels

def best_time(fn, min_seconds=KERNEL_POINT_SECONDS, min_reps=3, max_reps=1_000_000):
    """Best single-call time; repeat until ``min_seconds`` spent and ``min_reps`` done."""
    fn()                        # warm up: compile / fault pages outside the timing
    best, spent, reps = math.inf, 0.0, 0
    while reps < max_reps and (reps < min_reps or spent < min_seconds):
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        best = min(best, dt)
        spent += dt
        reps += 1
    return best, reps


def open_room(n: int):
    from harmonic_mpi.problem import Problem
    return Problem.build(np.zeros((n, n), dtype=bool), [(n // 2, n // 2)], kernel=9)


def bench_kernels(sizes, bandwidth_gbps) -> dict:
    from harmonic_mpi.estimate import flat
    from harmonic_mpi.field import ExtField
    from harmonic_mpi.kernels import numba_kernels as nk
    from harmonic_mpi.kernels import numpy_kernels as npk

    roofline = bandwidth_gbps * 1e9 / 24 / 1e6
    points = []
    for n in sizes:
        p = open_room(n)
        links = p.links_p
        we, wd = p.weights
        cells = n * n
        bufs = [np.zeros((n + 2, n + 2)), np.zeros((n + 2, n + 2))]
        bufs[0][1:-1, 1:-1] = 1.0
        bufs[1][1:-1, 1:-1] = 1.0

        def plain(kb):
            def run():
                kb.jacobi_plain(bufs[0], bufs[1], links, we, wd)
                bufs.reverse()
            return run

        t_nb, r_nb = best_time(plain(nk))
        big = n >= 1024
        t_np, r_np = best_time(plain(npk), min_reps=2 if big else 3,
                               max_reps=3 if n >= 2048 else 50)
        del bufs[:]

        f = ExtField.from_log(flat(p))
        g = f.copy()
        ext = [f, g]

        def ext_jacobi():
            a, b = ext
            nk.jacobi(a.m, a.lev, b.m, b.lev, links, we, wd)
            ext.reverse()

        t_ej, r_ej = best_time(ext_jacobi)
        h = ExtField.from_log(flat(p))
        t_sw, r_sw = best_time(lambda: nk.sweep(h.m, h.lev, links, we, wd, 1.0, 0, 0))
        del ext[:], f, g, h

        mc = lambda t: cells / t / 1e6  # noqa: E731
        pt = {"n": n, "cells": cells,
              "numba_plain_Mcells": mc(t_nb), "numba_plain_reps": r_nb,
              "numpy_plain_Mcells": mc(t_np), "numpy_plain_reps": r_np,
              "speedup_numba_over_numpy": t_np / t_nb,
              "roofline_fraction": mc(t_nb) / roofline,
              "numba_ext_jacobi_Mcells": mc(t_ej), "numba_ext_jacobi_reps": r_ej,
              "numba_ext_sweep_Mcells": mc(t_sw), "numba_ext_sweep_reps": r_sw}
        points.append(pt)
        log(f"  kernel n={n:5d}: numba {pt['numba_plain_Mcells']:8.1f}  numpy "
            f"{pt['numpy_plain_Mcells']:7.1f}  ext-jacobi {pt['numba_ext_jacobi_Mcells']:7.1f}  "
            f"ext-sweep {pt['numba_ext_sweep_Mcells']:7.1f} Mcell/s")
        del p, links

    tp = next((q for q in points if q["n"] == KERNEL_TARGET_N), None)
    targets = {"n": KERNEL_TARGET_N}
    if tp is not None:
        targets.update({
            "roofline_fraction": tp["roofline_fraction"], "roofline_fraction_min": KERNEL_TARGET_FRACTION,
            "roofline_fraction_pass": tp["roofline_fraction"] >= KERNEL_TARGET_FRACTION,
            "speedup": tp["speedup_numba_over_numpy"], "speedup_min": KERNEL_TARGET_SPEEDUP,
            "speedup_pass": tp["speedup_numba_over_numpy"] >= KERNEL_TARGET_SPEEDUP})
    return {"roofline_Mcells": roofline, "roofline_bytes_per_cell": 24,
            "timing": f"best single call; repeats until {KERNEL_POINT_SECONDS} s spent "
                      "(numpy: 2-3 calls from n >= 1024); numba compiled before timing",
            "room": "open n x n room, goal at the centre, links from Problem.build(...).links_p",
            "note": "the 24 B/cell model counts a write-allocate read of dst, the 16 B/element "
                    "copy does not, so a fraction above 1 is possible",
            "points": points, "targets": targets}
