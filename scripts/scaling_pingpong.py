"""bench_scaling's ``pingpong`` section: MPI ping-pong between two ranks, run as
``mpiexec -n 2 python3 scripts/bench_scaling.py --pingpong OUT`` (the hidden mode of
bench_scaling, which calls ``pingpong_worker``): half round-trip time per message
size, and the least-squares fit t = alpha + bytes / bandwidth that the models use."""
from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from scaling_common import PROG, run_cmd, tail

SCRIPT = Path(__file__).resolve().with_name("bench_scaling.py")   # the command run under mpiexec

# ping-pong: 8 B, then powers of 4 from 16 B to 4 MiB
PP_SIZES = [8] + [4 ** k for k in range(2, 12)]
PP_SECONDS = 0.2                           # timed round trips per size (at least PP_MIN_TRIPS)
PP_MIN_TRIPS = 10
PP_MAX_TRIPS = 1_000_000
PP_WARMUP_SECONDS = 0.02
TAG_PING, TAG_PONG, TAG_STOP = 1, 2, 3


# ---------------------------------------------------------------------------- ping-pong

def pingpong_worker(outfile: str) -> int:
    """The hidden mode: run under ``mpiexec -n 2``; rank 0 writes the table to OUTFILE."""
    from mpi4py import MPI
    comm = MPI.COMM_WORLD
    rank, size = comm.Get_rank(), comm.Get_size()
    if size != 2:
        if rank == 0:
            print(f"{PROG}: --pingpong needs exactly 2 ranks, got {size}", file=sys.stderr)
        return 1
    peer = 1 - rank
    rows = []
    for nbytes in PP_SIZES:
        sbuf = np.ones(nbytes, dtype=np.uint8)
        rbuf = np.zeros(nbytes, dtype=np.uint8)

        def timed(seconds, min_trips, max_trips):
            """Rank 0 pings until ``seconds`` have passed (and at least ``min_trips``), then
            sends an empty stop message; rank 1 answers every ping."""
            if rank == 1:
                st = MPI.Status()
                while True:
                    comm.Recv(rbuf, source=peer, tag=MPI.ANY_TAG, status=st)
                    if st.Get_tag() == TAG_STOP:
                        return None
                    comm.Send(sbuf, dest=peer, tag=TAG_PONG)
            stamps = np.zeros(max_trips)
            k = 0
            t_end = time.perf_counter() + seconds
            while k < max_trips:
                t0 = time.perf_counter()
                comm.Send(sbuf, dest=peer, tag=TAG_PING)
                comm.Recv(rbuf, source=peer, tag=TAG_PONG)
                t1 = time.perf_counter()
                stamps[k] = t1 - t0
                k += 1
                if k >= min_trips and t1 >= t_end:
                    break
            comm.Send(np.zeros(0, dtype=np.uint8), dest=peer, tag=TAG_STOP)
            return stamps[:k]

        timed(PP_WARMUP_SECONDS, 3, PP_MAX_TRIPS)      # warm up (connections, page faults)
        comm.Barrier()
        t0 = time.perf_counter()
        stamps = timed(PP_SECONDS, PP_MIN_TRIPS, PP_MAX_TRIPS)
        total = time.perf_counter() - t0
        count = len(stamps) if stamps is not None else 0
        if rank == 0:
            half = stamps / 2
            rows.append({"bytes": nbytes, "round_trips": count,
                         "half_rtt_median_us": float(np.median(half) * 1e6),
                         "half_rtt_min_us": float(half.min() * 1e6),
                         "half_rtt_mean_us": float(half.mean() * 1e6),
                         "seconds": total})
    if rank == 0:
        info = {"rows": rows, "mpi_vendor": list(MPI.get_vendor())}
        with open(outfile, "w", encoding="utf-8") as fh:
            json.dump(info, fh)
    return 0


def fit_alpha_beta(rows, key="half_rtt_median_us") -> dict:
    b = np.array([r["bytes"] for r in rows], dtype=float)
    t = np.array([r[key] for r in rows], dtype=float) * 1e-6
    a = np.column_stack([np.ones_like(b), b])
    (alpha, inv_bw), *_ = np.linalg.lstsq(a, t, rcond=None)
    # the same model fitted to relative error (each size counts alike): alpha is better
    # determined, since the plain fit is dominated by the large messages
    w = 1.0 / t
    (alpha_r, inv_bw_r), *_ = np.linalg.lstsq(a * w[:, None], t * w, rcond=None)
    pred = alpha + b * inv_bw
    return {"alpha_us": alpha * 1e6, "bandwidth_GBps": (1.0 / inv_bw) / 1e9 if inv_bw > 0 else None,
            "method": f"ordinary least squares of {key} over all {len(rows)} sizes",
            "max_relative_error": float(np.max(np.abs(pred - t) / t)),
            "relative_fit": {"alpha_us": alpha_r * 1e6,
                             "bandwidth_GBps": (1.0 / inv_bw_r) / 1e9 if inv_bw_r > 0 else None,
                             "method": "least squares of relative error (weights 1/t), for comparison"}}


def bench_pingpong(tmp: Path) -> dict:
    out = tmp / "pingpong.json"
    cmd = [shutil.which("mpiexec") or "mpiexec", "-n", 2, sys.executable, SCRIPT,
           "--pingpong", out]
    r = run_cmd(cmd)
    res = {"command": "mpiexec -n 2 python3 scripts/bench_scaling.py --pingpong OUT",
           "sizes_bytes": PP_SIZES, "seconds_per_size": PP_SECONDS, "min_round_trips": PP_MIN_TRIPS,
           "timing": "half of each round trip (Send then Recv of a numpy uint8 buffer); "
                     "median over the round trips of each size",
           "wall_seconds": r["wall_seconds"]}
    if r["error"] or r["returncode"] != 0 or not out.exists():
        res["error"] = r["error"] or f"exit status {r['returncode']}: {tail(r['stderr'])}"
        res["fit"] = None
        return res
    data = json.loads(out.read_text())
    res["rows"] = data["rows"]
    res["mpi_vendor"] = data.get("mpi_vendor")
    fit = fit_alpha_beta(data["rows"])
    if not (fit["alpha_us"] > 0 and fit["bandwidth_GBps"]):
        fit["note"] = ("the ordinary fit gave a non-positive alpha or bandwidth; the model uses "
                       "the relative fit instead")
        fit["used"] = fit["relative_fit"]
    res["fit"] = fit
    return res


def used_fit(pp) -> tuple:
    """(alpha seconds, bandwidth B/s) of this machine, or (None, None)."""
    fit = pp.get("fit")
    if not fit:
        return None, None
    f = fit.get("used", fit)
    if not (f["alpha_us"] and f["alpha_us"] > 0 and f["bandwidth_GBps"]):
        return None, None
    return f["alpha_us"] * 1e-6, f["bandwidth_GBps"] * 1e9
