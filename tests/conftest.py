"""Shared fixtures: where the real benchmark maps are, and small maps made here."""
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
MOVINGAI_DIR = ROOT.parent / "shared" / "maps" / "movingai"
NO_REAL_MAPS = f"real Moving AI maps not found at {MOVINGAI_DIR} (shared/ beside the repo is absent)"
OFFICE = ROOT / "harmonic_mpi" / "data" / "office.map"


def movingai(name: str) -> Path:
    path = MOVINGAI_DIR / f"{name}.map"
    if not path.exists():
        pytest.skip(NO_REAL_MAPS)
    return path


def real_maps() -> list:
    return sorted(MOVINGAI_DIR.glob("*.map")) if MOVINGAI_DIR.is_dir() else []


def pinch_map(n=40, density=0.35, seed=0) -> np.ndarray:
    """Random obstacles with many diagonal pinch points (two blocked orthogonals)."""
    rng = np.random.default_rng(seed)
    b = rng.random((n, n)) < density
    # carve explicit checkerboard pinches as well
    for y in range(2, n - 2, 6):
        for x in range(2, n - 2, 6):
            b[y, x] = b[y + 1, x + 1] = True
            b[y, x + 1] = b[y + 1, x] = False
    return b


def largest_component_cell(blocked: np.ndarray, seed: int = 0):
    """A free cell of the largest 4-connected component."""
    from harmonic_mpi.problem import components
    best = max(components(~blocked), key=lambda comp: comp.sum())   # first of the largest
    ys, xs = np.nonzero(best)
    k = np.random.default_rng(seed).integers(len(xs))
    return int(xs[k]), int(ys[k])
