"""Shared constants of every kernel backend: neighbour order, weights, exponent levels.

A block is a 2-D array with one ghost row and column on each side; ``links[i, j]``
is a byte whose bit ``k`` says that cell (i, j) is coupled to its neighbour
``(i + DI[k], j + DJ[k])``.  Cells with ``links == 0`` (blocked, goal, ghost, cut
off from the goal) are Dirichlet cells: kernels never write them.

The field is kept as V = 1 - U (goal 1, obstacles 0) in an *extended-exponent*
form: V = m * 2**(LEVEL_BITS * lev), mantissa ``m`` (float64) and level ``lev``
(int16).  Because every update sums positive terms of cells whose values differ by
small factors, this is the plain linear iteration with no underflow (float64 alone
underflows at e^-745; maze fields reach e^-1250 and far beyond).
"""
import numpy as np

# Neighbour k: E, N, W, S, NE, NW, SW, SE.  The opposite of k is k ^ 2.
DI = np.array([0, -1, 0, 1, -1, -1, 1, 1], dtype=np.int64)
DJ = np.array([1, 0, -1, 0, 1, -1, -1, 1], dtype=np.int64)
STEP = np.array([1.0] * 4 + [np.sqrt(2.0)] * 4)

KERNELS = {
    9: (0.2, 0.05),   # the paper's nine-point kernel: 1/5 edges, 1/20 corners
    5: (0.25, 0.0),
}

# numba freezes these into the cached kernels and checks only the kernels' own file:
# after changing one, delete harmonic_mpi/**/__pycache__ to recompile.
LEVEL_BITS = 128          # one level is a factor 2**128
RENORM_BITS = 256         # renormalise a mantissa once it leaves 2**+-256
MAX_LEVEL_STEP = 5        # clip neighbour level gaps: 2**(128*5) * 2**256 * 8 stays finite
SCALE = np.array([2.0 ** (LEVEL_BITS * d) for d in range(-MAX_LEVEL_STEP, MAX_LEVEL_STEP + 1)])
LN2 = float(np.log(2.0))


def kernel_weights(kernel: int) -> tuple[float, float]:
    try:
        return KERNELS[int(kernel)]
    except (KeyError, ValueError):
        raise ValueError(f"unknown kernel {kernel!r}: choose 9 (nine-point) or 5 (five-point)") from None


def colour_of(i, j):
    """Four colours (i&1, j&1): no two cells of a colour are 8-neighbours, so a
    colour pass is order-free and gives the same bits in any decomposition."""
    return ((i & 1) << 1) | (j & 1)
