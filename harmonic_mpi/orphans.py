"""A child that must not outlive its parent: Linux's PR_SET_PDEATHSIG, shared by
the rank's sentinel (mpi/sentinel.py: the rank's worker dies with it) and the
supervisor (service/supervisor.py: the job dies with it)."""
from __future__ import annotations

_PR_SET_PDEATHSIG = 1


def _lookup():
    try:
        import ctypes
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None                  # not Linux: no orphan guard


# Looked up at import: a child between fork and exec (a preexec_fn) only calls it.
_PRCTL = _lookup()


def die_with_parent(sig: int) -> bool:
    """This process gets ``sig`` when its parent dies; False where that cannot be had."""
    if _PRCTL is None:
        return False
    return _PRCTL(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
