"""Compiled row-wise MCF solves (numba). B: pairs, M/N: nodes of graph 0/1, K: Top-K.

The same problem and arithmetic as the numpy core of :mod:`sga.allocators.flow`
(candidates, ``-log`` of clipped scores, the penalty of the previous matches,
rounding to the integer cost grid, lexicographic (cost, priority) keys, the end on
a repeated state with the cheapest state of its cycle), written
as plain loops so that one F2S problem costs a few microseconds instead of a few
dozen numpy calls. Only the row-wise optimum is computed here: it is the exact
optimum with unlimited capacity; with a capacity it is exact while no node of
graph 1 is over-subscribed, and a sample where that happens is flagged for the
exact capacitated solver of :mod:`sga.allocators.flow`.

numba is optional at import: without it :data:`AVAILABLE` is False and the numpy
core runs instead (same results, slower for single problems).
"""

from __future__ import annotations

import math

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - numba is a dependency; kept optional
    numba = None

AVAILABLE = numba is not None

OK, NOT_FINITE, NEEDS_EXACT = 0, 1, 2  # per-sample status codes


def _distances(pos: np.ndarray, mask: np.ndarray, out: np.ndarray) -> None:
    """`out[i, q]` = sqrt((dx*dx + dy*dy) + dz*dz) for real nodes i, q."""
    n = pos.shape[0]
    for i in range(n):
        if not mask[i]:
            continue
        for q in range(n):
            if mask[q]:
                dx = pos[i, 0] - pos[q, 0]
                dy = pos[i, 1] - pos[q, 1]
                dz = pos[i, 2] - pos[q, 2]
                out[i, q] = math.sqrt((dx * dx + dy * dy) + dz * dz)


def priority(i: int, j: int, tie_span: int) -> float:
    """Tie-break priority ``1 + tie_span * j + h(i, j)`` (the hash of
    :func:`sga.allocators.problem.tiebreak_of`, in uint64 arithmetic)."""
    mask = np.uint64(0xFFFFFFFF)
    x = (
        np.uint64(i) * np.uint64(0x9E3779B1)
        + np.uint64(j) * np.uint64(0x85EBCA6B)
        + np.uint64(0x165667B1)
    ) & mask
    x ^= x >> np.uint64(15)
    x = (x * np.uint64(0x2C1B3C6D)) & mask
    x ^= x >> np.uint64(12)
    x = (x * np.uint64(0x297A2D39)) & mask
    x ^= x >> np.uint64(15)
    h = np.int64(x % np.uint64(tie_span))
    return float(np.int64(1) + np.int64(tie_span) * np.int64(j) + h)


def _dist(a: np.ndarray, i: int, b: np.ndarray, q: int) -> float:
    """sqrt((dx*dx + dy*dy) + dz*dz): the same arithmetic as :func:`_distances`."""
    dx = a[i, 0] - b[q, 0]
    dy = a[i, 1] - b[q, 1]
    dz = a[i, 2] - b[q, 2]
    return math.sqrt((dx * dx + dy * dy) + dz * dz)


def _penalty(
    i: int,
    j: int,
    matches: np.ndarray,
    a0: np.ndarray,
    a1: np.ndarray,
    d0: np.ndarray,
    d1: np.ndarray,
    tables: bool,
) -> float:
    """``max_{q != i, matches[q] >= 0} |d0(i, q) - d1(j, matches[q])|`` (0 if none)."""
    pen = 0.0
    for q in range(matches.shape[0]):
        ell = matches[q]
        if q != i and ell >= 0:
            if tables:
                v = abs(d0[i, q] - d1[j, ell])
            else:
                v = abs(_dist(a0, i, a0, q) - _dist(a1, j, a1, ell))
            if v > pen:
                pen = v
    return pen


def _state_cost(
    state: np.ndarray,
    s: int,
    cand_j: np.ndarray,
    cand_nl: np.ndarray,
    ncand: np.ndarray,
    mask0: np.ndarray,
    a0: np.ndarray,
    a1: np.ndarray,
    d0: np.ndarray,
    d1: np.ndarray,
    tables: bool,
    cunm: float,
    lam: float,
    scale: float,
) -> float:
    """Rounded cost of matches `state` `[M]`, its penalty taken against itself."""
    m = state.shape[0]
    total = 0.0
    for i in range(m):
        if not mask0[i]:
            continue
        j = state[i]
        if j < 0:
            total += cunm
            continue
        nl = 0.0
        for c in range(ncand[i]):
            if cand_j[i, c] == j:
                nl = cand_nl[i, c]
        pen = _penalty(i, j, state, a0, a1, d0, d1, tables)
        total += np.rint((nl + lam * pen) * scale)
    return total


def rowwise_mcf(
    p: np.ndarray,
    pos0: np.ndarray,
    pos1: np.ndarray,
    mask0: np.ndarray,
    mask1: np.ndarray,
    tables: bool,
    params: np.ndarray,
    kk: int,
    max_iter: int,
    cap: int,
    out: np.ndarray,
    status: np.ndarray,
) -> None:
    """Fill matches0 `out [B, M]` and `status [B]` (OK / NOT_FINITE / NEEDS_EXACT).

    Args:
        p: scores `[B, M, N]` float32 or float64 (read as float64), any strides;
            pos0 `[B, M, 3]`, pos1 `[B, N, 3]`.
        mask0: `[B, M]` bool; mask1: `[B, N]` bool.
        tables: tabulate the pairwise distances (`[M, M]`, `[N, N]`); False
            computes each where it is needed (same values, memory O(M + N)).
        params: float64 ``[tau, unmatched key, span, lam, COST_SCALE, P_EPS,
            TIE_SPAN]``.
        kk: candidates per row (Top-K, <= N).
        max_iter: maximal number of solves.
        cap: units a node of graph 1 may take; -1 = unlimited.
    """
    tau, sink_key, span, lam, scale, eps = (
        params[0],
        params[1],
        params[2],
        params[3],
        params[4],
        params[5],
    )
    tie_span = np.int64(params[6])
    b, m, n = p.shape
    cand_j = np.empty((m, max(kk, 1)), dtype=np.int64)
    cand_nl = np.empty((m, max(kk, 1)))
    ncand = np.zeros(m, dtype=np.int64)
    taken = np.zeros(n, dtype=np.bool_)
    d0 = np.zeros((m, m) if tables else (1, 1))
    d1 = np.zeros((n, n) if tables else (1, 1))
    prev = np.empty(m, dtype=np.int64)
    new = np.empty(m, dtype=np.int64)
    load = np.zeros(n, dtype=np.int64)
    hist = np.empty((max_iter + 1, m), dtype=np.int64)  # the states so far
    for s in range(b):
        status[s] = OK
        for i in range(m):
            out[s, i] = -1
        finite = True
        for i in range(m):
            if mask0[s, i]:
                for j in range(n):
                    if mask1[s, j] and not math.isfinite(p[s, i, j]):
                        finite = False
        if not finite:
            status[s] = NOT_FINITE
            continue
        # C = {(i, j) : P[i, j] >= tau and j in Top-K(i)}; ties -> lower j
        for i in range(m):
            ncand[i] = 0
            if not mask0[s, i]:
                continue
            for j in range(n):
                taken[j] = False
            for _ in range(kk):
                best_j = -1
                best = 0.0
                for j in range(n):
                    if mask1[s, j] and not taken[j]:
                        if best_j < 0 or p[s, i, j] > best:
                            best, best_j = p[s, i, j], j
                if best_j < 0:
                    break
                taken[best_j] = True
                if best >= tau:
                    c = ncand[i]
                    cand_j[i, c] = best_j
                    cand_nl[i, c] = -math.log(min(max(best, eps), 1.0))
                    ncand[i] = c + 1
        if tables:
            _distances(pos0[s], mask0[s], d0)
            _distances(pos1[s], mask1[s], d1)
        a0, a1 = pos0[s], pos1[s]
        for i in range(m):
            prev[i] = -1
            hist[0, i] = -1
        nhist = 1
        for _ in range(max_iter):
            for i in range(m):
                best_key = sink_key  # the sink: priority 0, wins ties
                best_j = -1
                for c in range(ncand[i]):
                    j = cand_j[i, c]
                    pen = _penalty(i, j, prev, a0, a1, d0, d1, tables)
                    chat = np.rint((cand_nl[i, c] + lam * pen) * scale)
                    key = chat * span + priority(i, j, tie_span)
                    if key < best_key:
                        best_key, best_j = key, j
                new[i] = best_j
            if cap >= 0:
                for j in range(n):
                    load[j] = 0
                over = False
                for i in range(m):
                    if new[i] >= 0:
                        load[new[i]] += 1
                        if load[new[i]] > cap:
                            over = True
                if over:
                    status[s] = NEEDS_EXACT
                    break
            # a state seen before ends the iteration (the last one: converged)
            seen = -1
            for t in range(nhist):
                same = True
                for i in range(m):
                    if hist[t, i] != new[i]:
                        same = False
                        break
                if same:
                    seen = t
                    break
            if seen >= 0:
                best_t, best_cost = seen, np.inf
                for t in range(seen, nhist):  # a cycle: its cheapest state
                    c = _state_cost(
                        hist[t],
                        s,
                        cand_j,
                        cand_nl,
                        ncand,
                        mask0[s],
                        a0,
                        a1,
                        d0,
                        d1,
                        tables,
                        sink_key / span,
                        lam,
                        scale,
                    )
                    if c < best_cost:
                        best_t, best_cost = t, c
                for i in range(m):
                    prev[i] = hist[best_t, i]
                break
            for i in range(m):
                prev[i] = new[i]
                hist[nhist, i] = new[i]
            nhist += 1
        if status[s] == OK:
            for i in range(m):
                out[s, i] = prev[i]


if AVAILABLE:
    priority = numba.njit(cache=True, nogil=True)(priority)
    _dist = numba.njit(cache=True, nogil=True)(_dist)
    _distances = numba.njit(cache=True, nogil=True)(_distances)
    _penalty = numba.njit(cache=True, nogil=True, inline="always")(_penalty)
    _state_cost = numba.njit(cache=True, nogil=True)(_state_cost)
    rowwise_mcf = numba.njit(cache=True, nogil=True)(rowwise_mcf)
