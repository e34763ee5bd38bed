"""Iterative min-cost-flow allocator (fast, exact). B: pairs, M/N: nodes of graph 0/1.

The problem (paper Sec. 4.1, "Allocator"): each node i of graph 0 sends one unit of
flow, either along a candidate edge (i, j) to node j of graph 1 or straight to the
sink at cost ``c_unmatched``; node j of graph 1 forwards at most ``cap_max`` units
(None = unlimited, i.e. many-to-one). Candidates are
``C = {(i, j) : P[i, j] >= tau and j in Top-K(i)}`` with cost
``-log P[i, j] + lam * pen(i, j)``, where
``pen(i, j) = max_{(k, l) in M_prev, k != i} |d0(i, k) - d1(j, l)|`` (0 when that set
is empty, in particular in the first iteration). The problem is re-solved with the
penalty of the previous matches until they stop changing or ``max_iter`` solves.

Two choices the paper leaves open, made here (README, "MCF"):

* ``k != i``: a node's own previous match is not part of its penalty. The paper's
  max over all of ``M_prev`` would include ``(i, m_prev(i))``, i.e. the term
  ``d1(j, m_prev(i))``: a penalty for moving away from the previous match that
  grows with the distance moved, which makes the iteration sticky rather than
  geometric.
* **Cycles.** The iteration can oscillate (e.g. two far-apart rows on one column:
  both matched, then both unmatched by the penalty, then both matched again), and
  with a fixed ``max_iter`` the answer would depend on its parity. A state seen
  before ends the iteration; of the states of the cycle, the one with the lowest
  rounded cost *with its penalty taken against itself* (the cost it would have
  as a fixed point; unmatched rows ``c_unmatched``) is returned, the first
  visited on ties. A fixed point is the cycle of one state.

The problem is defined on integers so that this solver and the networkx reference
(:func:`sga.allocators.mcf_networkx`, which needs integer costs) solve *the same*
problem and the optimum is reproducible:

* costs are rounded to ``round(cost * COST_SCALE)`` (half to even) for the candidate
  edges and for the unmatched edge alike; differences below ``1 / COST_SCALE`` are
  ties;
* exact ties are broken lexicographically: among the flows of minimal rounded cost
  the one with the smallest sum of the fixed priorities ``r[i, j]``
  (:func:`tiebreak_priority`; 0 for the unmatched edge, >= 1 for candidate edges) is
  taken. On ties the unmatched edge wins, then the lower column index of graph 1;
  the small pseudo-random part of ``r`` breaks the "swap" ties of the capacitated
  case (two rows trading two columns at equal cost), which a priority linear in
  (i, j) would leave tied. With unlimited capacity the tie-broken optimum is always
  unique; with finite capacity it is unique unless two optimal flows also have equal
  priority sums (rare; the equivalence test then checks equal objectives).

Two exact solvers share that arithmetic: a compiled row-wise one
(:mod:`sga.allocators.flow_jit`, numba; a few microseconds per F2S problem) and a
numpy one that also solves the capacitated case exactly; the compiled one hands
the samples whose row-wise optimum over-subscribes a capacity to the numpy one.

Ordering of Top-K ties: the K largest entries with a stable sort, so equal scores
prefer the lower column index. Scores are probabilities: ``-log`` is taken of
``clip(P, 1e-12, 1)``.
"""

from __future__ import annotations

import functools

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from sga.allocators import flow_jit
from sga.allocators.problem import (
    C_UNMATCHED,
    COST_SCALE,
    LAM,
    MAX_ITER,
    P_EPS,
    TAU,
    TIE_SPAN,
    TOP_K,
    check_params,
    tiebreak_of,
    tiebreak_priority,
)

__all__ = ["COST_SCALE", "P_EPS", "TIE_SPAN", "mcf", "mcf_single", "tiebreak_priority"]

_EXACT = 2**52  # float64 integers below this are exact, sums included
_CHUNK = 2**22  # batch chunks keep the work arrays below this many entries
_TABLE_MAX = 2**15  # tabulate the penalty terms up to this many entries
_DIST_TABLE_MAX = 2**22  # compiled solver: distance tables up to this many entries
USE_JIT = flow_jit.AVAILABLE  # compiled row-wise solves (numba); False = numpy only


@functools.lru_cache(maxsize=16)
def _tiebreak_cached(m: int, n: int) -> np.ndarray:
    """Read-only float64 priorities `[m, n]` (exact integers), cached per shape."""
    out = tiebreak_of(np.arange(m)[:, None], np.arange(n)[None, :])
    out.flags.writeable = False
    return out


def _tiebreak_span(m: int, n: int) -> float:
    """1 + the largest priority of an `[m, n]` grid, from its last column alone
    (``TIE_SPAN * j`` dominates: the maximum lies in column n - 1)."""
    if m == 0 or n == 0:
        return 1.0
    return float(tiebreak_of(np.arange(m), np.full(m, n - 1)).max()) + 1.0


def _assign_capped_one(
    chat: np.ndarray, ok: np.ndarray, r: np.ndarray, cunm: float, cap: int
) -> np.ndarray:
    """Exact capacitated optimum `[M]` of one problem via an assignment solver.

    The columns are ``cap`` copies of each node of graph 1 (fewer when fewer rows
    can use it) plus one private sink column per row; `linear_sum_assignment` then
    solves exactly the flow problem (an integral min-cost flow on this bipartite
    network is an assignment). Only candidates strictly cheaper than the sink are
    kept (`ok`): an edge at least as expensive as the sink is never optimal, since
    sending that row to its sink instead costs less (ties: priority 0 < r) and frees
    capacity. Costs are ``chat * W + r`` with
    ``W > rows * max(r)`` so the priority sum only breaks ties of the rounded cost;
    all values stay integers below 2**52, where float64 arithmetic is exact.
    """
    m, n = chat.shape
    out = np.full(m, -1, dtype=np.int64)
    rows = np.flatnonzero(ok.any(axis=1))
    if rows.size == 0 or cap == 0:
        return out
    okr = ok[rows]  # [R, N]
    cols = np.flatnonzero(okr.any(axis=0))
    copies = np.minimum(cap, okr[:, cols].sum(axis=0))
    col_of = np.repeat(cols, copies)  # [T] node of graph 1 for each copy column
    nr = rows.size
    w = float(nr * int(r[rows][okr].max()) + 1)
    if nr * (cunm * w + float(r.max())) >= _EXACT:
        raise ValueError(
            f"mcf: a capacitated problem of {nr} competing rows x {n} columns with "
            f"c_unmatched={cunm / COST_SCALE:g} exceeds float64's exact integer "
            "range (2^52); use cap_max=None (the paper's many-to-one MCF), fewer "
            "nodes, or a smaller c_unmatched"
        )
    cost_r = chat[rows] * w + r[rows]  # [R, N]
    big = np.where(okr, cost_r, np.inf)[:, col_of]  # [R, T]
    sink = np.full((nr, nr), np.inf)
    np.fill_diagonal(sink, cunm * w)
    ri, ci = linear_sum_assignment(np.concatenate([big, sink], axis=1))
    t = col_of.size
    out[rows[ri]] = np.where(ci < t, col_of[np.minimum(ci, t - 1)], -1)
    return out


def _pairwise_dist(pos: np.ndarray) -> np.ndarray:
    """Distances `[B, N, N]` of `[B, N, 3]` as sqrt((dx*dx + dy*dy) + dz*dz)."""
    d = [pos[:, :, None, c] - pos[:, None, :, c] for c in range(3)]
    return np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])


def _state_cost(
    state: np.ndarray,
    p: np.ndarray,
    pos0: np.ndarray,
    pos1: np.ndarray,
    mask0: np.ndarray,
    lam: float,
    cunm: float,
) -> float:
    """The rounded cost of matches `state` `[M]` of one problem, its penalty taken
    against itself (what the flow would cost at a fixed point); `cunm` rounded."""
    d0 = _pairwise_dist(pos0[None])[0]
    d1 = _pairwise_dist(pos1[None])[0]
    total = 0.0
    for i in np.flatnonzero(mask0):
        j = int(state[i])
        if j < 0:
            total += cunm
            continue
        pen = 0.0
        for q in np.flatnonzero(state >= 0):
            if q != i:
                pen = max(pen, abs(d0[i, q] - d1[j, state[q]]))
        nl = -np.log(min(max(float(p[i, j]), P_EPS), 1.0))
        total += float(np.rint((nl + lam * pen) * COST_SCALE))
    return total


def _key_grid(m: int, n: int, c_unmatched: float) -> tuple[float, float]:
    """The span of the tie-break priorities and the rounded unmatched cost of the
    lexicographic keys ``cost * span + priority`` (sink: priority 0)."""
    span = _tiebreak_span(m, n)
    cunm = float(np.rint(c_unmatched * COST_SCALE))
    if abs(cunm) * span >= 2**52:  # keys must stay exact float64 integers
        raise ValueError(f"c_unmatched={c_unmatched} is too large")
    return span, cunm


def _has_overflow(matches0: np.ndarray, n: int, cap_max: int) -> bool:
    """Whether some node of graph 1 receives more than `cap_max` of `matches0` `[M]`."""
    hit = matches0[matches0 >= 0]
    return hit.size > cap_max and int(np.bincount(hit, minlength=n).max()) > cap_max


def _mcf_core(
    p: np.ndarray,
    pos0: np.ndarray,
    pos1: np.ndarray,
    mask0: np.ndarray,
    mask1: np.ndarray,
    tau: float,
    k: int,
    c_unmatched: float,
    lam: float,
    max_iter: int,
    cap_max: int | None,
) -> np.ndarray:
    """Batched core on float64 arrays (`p` `[B, M, N]`); returns matches0 `[B, M]`.

    The compiled row-wise solver (:mod:`sga.allocators.flow_jit`) when numba is
    there; samples whose row-wise optimum over-subscribes a capacity, and every
    sample without numba, go through :func:`_mcf_numpy`. Both give the same
    matches (same arithmetic on the same integer costs).
    """
    check_params(tau, k, max_iter, cap_max, lam)
    b, m, n = p.shape
    args = (tau, k, c_unmatched, lam, max_iter, cap_max)
    if not USE_JIT or m == 0 or n == 0 or k == 0:
        return _mcf_numpy(p, pos0, pos1, mask0, mask1, *args)
    span, cunm = _key_grid(m, n, c_unmatched)
    params = np.array([tau, cunm * span, span, lam, COST_SCALE, P_EPS, TIE_SPAN])
    out = np.empty((b, m), dtype=np.int64)
    status = np.empty(b, dtype=np.int64)
    if p.dtype not in (np.float32, np.float64):
        p = p.astype(np.float64)
    flow_jit.rowwise_mcf(
        p,  # float32 or float64, any strides: no [B, M, N] copy
        *(np.ascontiguousarray(a) for a in (pos0, pos1, mask0, mask1)),
        m * m + n * n <= _DIST_TABLE_MAX,
        params,
        min(k, n),
        max_iter,
        -1 if cap_max is None else cap_max,
        out,
        status,
    )
    if not status.any():
        return out
    if (status == flow_jit.NOT_FINITE).any():
        raise ValueError("mcf: scores of real nodes must be finite")
    redo = np.flatnonzero(status == flow_jit.NEEDS_EXACT)
    sel = (p[redo], pos0[redo], pos1[redo], mask0[redo], mask1[redo])
    out[redo] = _mcf_numpy(*sel, *args)
    return out


def _mcf_numpy(
    p: np.ndarray,
    pos0: np.ndarray,
    pos1: np.ndarray,
    mask0: np.ndarray,
    mask1: np.ndarray,
    tau: float,
    k: int,
    c_unmatched: float,
    lam: float,
    max_iter: int,
    cap_max: int | None,
) -> np.ndarray:
    """Batched numpy core (`p` `[B, M, N]`); returns matches0 `[B, M]`.

    Works on the flat list of candidate edges of the whole batch (C <= B*M*K): an
    iteration is a few numpy calls, on the samples that have not converged yet (a
    converged sample would return the same matches again, so dropping it equals
    stopping each sample on its own). For small problems the penalty terms
    |d0(i, k) - d1(j, l)| of every candidate, k and l are tabulated once
    (`[C, M, N+1]`, up to ``_TABLE_MAX`` entries: fewer calls per iteration); else
    they are gathered per iteration (`[C, M]`). Parameters are checked by
    :func:`_mcf_core`.
    """
    p = np.asarray(p, dtype=np.float64)  # float64 arithmetic, as the compiled path
    b, m, n = p.shape
    prev = np.full((b, m), -1, dtype=np.int64)
    if m == 0 or n == 0 or k == 0:
        return prev
    kk = min(k, n)
    per_sample = 8 * max(m, n) ** 2 + m * kk * max(m, n)  # work array entries
    if b > 1 and b * per_sample > _CHUNK:  # samples are independent: split the batch
        step = max(1, _CHUNK // per_sample)
        args = (tau, k, c_unmatched, lam, max_iter, cap_max)
        for s in range(0, b, step):
            sl = slice(s, s + step)
            sel = (p[sl], pos0[sl], pos1[sl], mask0[sl], mask1[sl])
            prev[sl] = _mcf_numpy(*sel, *args)
        return prev
    valid = mask0[:, :, None] & mask1[:, None, :]
    pm = np.where(valid, p, -np.inf)
    if not np.isfinite(pm[valid]).all():
        raise ValueError("mcf: scores of real nodes must be finite")
    # C = {(i, j) : P[i, j] >= tau and j in Top-K(i)}; stable: ties -> lower j
    top = np.argsort(-pm, axis=2, kind="stable")[:, :, :kk]  # [B, M, K]
    flat = np.arange(b * m * kk)
    cb, ci = flat // (m * kk), flat // kk % m
    cj = top.ravel()
    pc = pm[cb, ci, cj]
    keep = pc >= tau  # padding is -inf
    if not keep.any():
        return prev
    cb, ci, cj, pc = cb[keep], ci[keep], cj[keep], pc[keep]  # [C]
    nl = -np.log(np.minimum(np.maximum(pc, P_EPS), 1.0))
    span, cunm = _key_grid(m, n, c_unmatched)
    rc = tiebreak_of(ci, cj)
    if b == 1:  # same arithmetic, one call
        d0c = cdist(pos0[0, ci], pos0[0])  # [C, M] = d0[b, i, :]
        d1c = cdist(pos1[0, cj], pos1[0])  # [C, N] = d1[b, j, :]
    else:
        d0c = _pairwise_dist(pos0)[cb, ci]
        d1c = _pairwise_dist(pos1)[cb, cj]
    table = None
    qrange = np.arange(m)[None, :]
    if ci.size * m * (n + 1) <= _TABLE_MAX:
        table = np.zeros((ci.size, m, n + 1))  # l = N: "k is unmatched", term 0
        table[:, :, :n] = np.abs(d0c[:, :, None] - d1c[:, None, :])  # [C, M, N]
        table[np.arange(ci.size), ci, :] = 0.0  # k = i is excluded; 0 is neutral
    # Unlimited capacity: the rows share no constraint, so the flow LP splits into
    # one problem per row, "send my unit along my cheapest option (an edge or the
    # sink)": its optimum is every row's own cheapest option, unique with priorities
    # distinct within a row. Key = lexicographic (cost, priority), the sink last
    # column with priority 0: it wins ties, and every candidate not strictly cheaper.
    sidx = np.arange(b)  # samples still iterating (S); lb: local sample of each edge
    lb = cb
    lin = (lb * m + ci) * (n + 1) + cj  # flat index of each edge into key [S, M, N+1]
    template = np.full((b, m, n + 1), np.inf)
    template[:, :, n] = cunm * span
    history = [prev.copy()]  # the states so far `[B, M]` each, the start first
    for _ in range(max_iter):
        cur = prev[sidx]  # [S, M]
        prevc = np.where(cur < 0, n, cur)[lb]  # [C, M]
        crange = np.arange(ci.size)[:, None]
        if table is not None:
            pen = table[crange, qrange, prevc].max(axis=1)  # [C]
        else:
            has = prevc < n
            d1l = d1c[crange, np.where(has, prevc, 0)]  # [C, M] = d1[b, j, prev[k]]
            use = has & (qrange != ci[:, None])
            pen = np.where(use, np.abs(d0c - d1l), 0.0).max(axis=1)
        chat = np.rint((nl + lam * pen) * COST_SCALE)  # pen = 0 without matches
        key = template[: sidx.size].copy()
        key.reshape(-1)[lin] = chat * span + rc
        best = key.argmin(axis=2)  # [S, M]
        new = np.where(best == n, -1, best)
        if cap_max is not None:
            # the row-wise optimum solves a relaxation; where it is feasible it is
            # also the (unique) capacitated optimum, elsewhere solve exactly
            for s in range(sidx.size):
                if _has_overflow(new[s], n, cap_max):
                    sel = lb == s
                    chat_d = np.zeros((m, n))
                    ok_d = np.zeros((m, n), dtype=bool)
                    chat_d[ci[sel], cj[sel]] = chat[sel]
                    ok_d[ci[sel], cj[sel]] = chat[sel] < cunm
                    r = _tiebreak_cached(m, n)  # dense, like this exact solve
                    new[s] = _assign_capped_one(chat_d, ok_d, r, cunm, cap_max)
        changed = (new != cur).any(axis=1)  # [S]
        # a state seen before, not the last one: a cycle; keep its cheapest state
        seen = np.stack(history)[:, sidx]  # [T, S, M]
        cyc = (seen == new[None]).all(axis=2)  # [T, S]
        for s in np.flatnonzero(cyc.any(axis=0) & changed):
            cycle = seen[int(np.argmax(cyc[:, s])) :, s]
            g = int(sidx[s])
            sample = (p[g], pos0[g], pos1[g], mask0[g])
            costs = [_state_cost(st, *sample, lam, cunm) for st in cycle]
            new[s] = cycle[int(np.argmin(costs))]  # ties: the first visited
            changed[s] = False
        prev[sidx] = new
        history.append(prev.copy())
        if not changed.any():
            break
        if not changed.all():  # converged samples are final: drop their edges
            keep_c = changed[lb]
            lb = (np.cumsum(changed) - 1)[lb[keep_c]]
            lin = (lb * m + ci[keep_c]) * (n + 1) + cj[keep_c]
            sidx = sidx[changed]
            ci, cj, nl, rc = ci[keep_c], cj[keep_c], nl[keep_c], rc[keep_c]
            d0c, d1c = d0c[keep_c], d1c[keep_c]
            if table is not None:
                table = table[keep_c]
    return prev


def mcf_single(
    P: np.ndarray,
    pos0: np.ndarray,
    pos1: np.ndarray,
    tau: float = TAU,
    k: int = TOP_K,
    c_unmatched: float = C_UNMATCHED,
    lam: float = LAM,
    max_iter: int = MAX_ITER,
    cap_max: int | None = None,
) -> np.ndarray:
    """Iterative min-cost-flow matches of one problem (see the module docstring).

    Args:
        P: match probabilities `[M, N]` (no dustbin).
        pos0: positions of graph 0 `[M, 3]`.
        pos1: positions of graph 1 `[N, 3]`.
        tau: minimal score of a candidate edge.
        k: candidate edges per row (Top-K of the row).
        c_unmatched: cost of leaving a node of graph 0 unmatched.
        lam: weight of the geometry penalty.
        max_iter: maximal number of flow solves.
        cap_max: units a node of graph 1 can take; None = unlimited.

    Returns:
        matches0 `[M]` int64: index into graph 1 or -1.
    """
    p = np.asarray(P, dtype=np.float64)
    if p.ndim != 2:
        raise ValueError(f"P must be [M, N], got shape {p.shape}")
    m, n = p.shape
    a = np.asarray(pos0, dtype=np.float64).reshape(1, m, 3)
    c = np.asarray(pos1, dtype=np.float64).reshape(1, n, 3)
    ones0, ones1 = np.ones((1, m), dtype=bool), np.ones((1, n), dtype=bool)
    out = _mcf_core(
        p[None], a, c, ones0, ones1, tau, k, c_unmatched, lam, max_iter, cap_max
    )
    return out[0]


@torch.no_grad()
def mcf(
    scores: torch.Tensor,
    pos0: torch.Tensor,
    pos1: torch.Tensor,
    tau: float = TAU,
    k: int = TOP_K,
    c_unmatched: float = C_UNMATCHED,
    lam: float = LAM,
    max_iter: int = MAX_ITER,
    cap_max: int | None = None,
    mask0: torch.Tensor | None = None,
    mask1: torch.Tensor | None = None,
    dustbin: bool = True,
) -> torch.Tensor:
    """Iterative min-cost-flow allocation of a padded batch (exact, CPU).

    Args:
        scores: match probabilities `[B, M+1, N+1]` with dustbin (``dustbin=True``;
            the dustbin row/column are ignored, ``c_unmatched`` plays their part) or
            `[B, M, N]` (``dustbin=False``).
        pos0: positions of graph 0 `[B, M, 3]`.
        pos1: positions of graph 1 `[B, N, 3]`.
        tau: minimal score of a candidate edge (paper: 0.3).
        k: candidate edges per row, Top-K of the row (paper: 5).
        c_unmatched: cost of leaving a node of graph 0 unmatched (paper: 2.0).
        lam: weight of the geometry penalty (paper: 1.0).
        max_iter: maximal number of flow solves (paper: 5).
        cap_max: units a node of graph 1 can take; None = unlimited (paper).
        mask0: `[B, M]` bool, True = real node; None = all real.
        mask1: `[B, N]` bool, True = real node; None = all real.
        dustbin: whether `scores` carries the dustbin row and column.

    Returns:
        matches0 `[B, M]` long on the device of `scores`: index into graph 1, -1 for
        unmatched and for padding.
    """
    s = scores[:, :-1, :-1] if dustbin else scores
    b, m, n = s.shape
    if pos0.shape[:2] != (b, m) or pos1.shape[:2] != (b, n):
        raise ValueError(
            f"pos0 {tuple(pos0.shape)} / pos1 {tuple(pos1.shape)} do not fit "
            f"scores {tuple(scores.shape)} (dustbin={dustbin})"
        )
    m0 = torch.ones(b, m, dtype=torch.bool) if mask0 is None else mask0.bool().cpu()
    m1 = torch.ones(b, n, dtype=torch.bool) if mask1 is None else mask1.bool().cpu()
    zero = torch.zeros((), dtype=torch.float64)
    p0 = torch.where(m0[:, :, None], pos0.detach().cpu().double(), zero)  # padding
    p1 = torch.where(m1[:, :, None], pos1.detach().cpu().double(), zero)  # may be NaN
    s = s.detach().cpu()
    if s.dtype not in (torch.float32, torch.float64):
        s = s.double()  # float32 is read as float64 (exact): no [B, M, N] copy
    out = _mcf_core(
        s.numpy(),
        p0.numpy(),
        p1.numpy(),
        m0.numpy(),
        m1.numpy(),
        tau,
        k,
        c_unmatched,
        lam,
        max_iter,
        cap_max,
    )
    return torch.from_numpy(out).to(scores.device)
