"""The integer MCF problem shared by the fast solver and the networkx reference.

M/N: nodes of graph 0/1. Only the *definition* lives here: the cost grid, the
score clipping, the fixed tie-break priorities and the parameter checks.
:mod:`sga.allocators.flow` (fast) and :mod:`sga.allocators.flow_reference`
(networkx oracle) both import it and nothing from each other, so the equivalence
tests compare two independent solvers of one problem.
"""

from __future__ import annotations

import numpy as np

COST_SCALE = 2**16  # integer cost grid (networkx needs integer weights)
P_EPS = 1e-12  # scores are clipped to [P_EPS, 1] before -log
# the paper's MCF parameters (appendix): candidate threshold, Top-K candidates per
# row, cost of an unmatched node, weight of the geometry penalty, flow solves
TAU = 0.3
TOP_K = 5
C_UNMATCHED = 2.0
LAM = 1.0
MAX_ITER = 5
TIE_SPAN = 256  # pseudo-random part of the tie-break priority, in [0, TIE_SPAN)


def tiebreak_priority(m: int, n: int) -> np.ndarray:
    """Fixed tie-break priorities `[m, n]` int64: ``1 + TIE_SPAN * j + h(i, j)``.

    ``h`` is a 32-bit integer hash of (i, j) reduced to ``[0, TIE_SPAN)``; the priority
    depends on (i, j) only, never on padding or problem size, and is distinct within a
    row (the ``TIE_SPAN * j`` part dominates).
    """
    return tiebreak_of(np.arange(m)[:, None], np.arange(n)[None, :]).astype(np.int64)


def tiebreak_of(i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Priorities ``1 + TIE_SPAN * j + h(i, j)`` of index arrays (broadcast), float64.

    The same 32-bit hash as :func:`sga.allocators.flow_jit.priority`, so the
    compiled solver computes each priority where it needs it instead of reading
    an `[M, N]` table.
    """
    mask = np.uint64(0xFFFFFFFF)
    i = np.asarray(i).astype(np.uint64)
    j = np.asarray(j).astype(np.uint64)
    x = (
        i * np.uint64(0x9E3779B1) + j * np.uint64(0x85EBCA6B) + np.uint64(0x165667B1)
    ) & mask
    x ^= x >> np.uint64(15)
    x = (x * np.uint64(0x2C1B3C6D)) & mask
    x ^= x >> np.uint64(12)
    x = (x * np.uint64(0x297A2D39)) & mask
    x ^= x >> np.uint64(15)
    h = (x % np.uint64(TIE_SPAN)).astype(np.int64)
    return (1 + TIE_SPAN * j.astype(np.int64) + h).astype(np.float64)


def check_params(
    tau: float, k: int, max_iter: int, cap_max: int | None, lam: float = 0.0
) -> None:
    """Validate the scalar parameters shared by all MCF entry points."""
    if not (np.isfinite(lam) and lam >= 0):
        raise ValueError(f"lam must be finite and >= 0, got {lam}")
    if max_iter < 1:
        raise ValueError(f"max_iter must be >= 1, got {max_iter}")
    if k < 0:
        raise ValueError(f"k must be >= 0, got {k}")
    if cap_max is not None and cap_max < 0:
        raise ValueError(f"cap_max must be None or >= 0, got {cap_max}")
    if not np.isfinite(tau):
        raise ValueError(f"tau must be finite, got {tau}")
