"""Reference min-cost-flow allocator with networkx. M/N: nodes of graph 0/1.

Written straight from the paper's definition (Sec. 4.1) in plain Python loops, to be
the oracle of the fast solver :mod:`sga.allocators.flow`. It shares only the
*problem definition* with it (:mod:`sga.allocators.problem`: the integer cost
grid ``COST_SCALE`` and the fixed tie-break priorities) and imports nothing from
the fast solver. Slow: use it for
tests and benchmarks, not for evaluation.
"""

from __future__ import annotations

import math

import networkx as nx
import numpy as np

from sga.allocators.problem import (
    C_UNMATCHED,
    COST_SCALE,
    LAM,
    MAX_ITER,
    P_EPS,
    TAU,
    TOP_K,
    check_params,
    tiebreak_priority,
)


def solve_flow_networkx(
    m: int,
    n: int,
    costs: dict[tuple[int, int], int],
    r: np.ndarray,
    c_unmatched: int,
    cap_max: int | None,
) -> np.ndarray:
    """One min-cost-flow solve on integer costs; returns matches0 `[m]` int64.

    Network: source s -> a_i (cap 1, cost 0); a_i -> b_j for each candidate (i, j)
    (cap 1, cost ``costs[i, j]``); a_i -> t (cap 1, cost ``c_unmatched``); b_j -> t
    (cap ``cap_max``, none when None). Supply m at s, demand m at t. The weights are
    ``cost * W + r`` (``r`` = 0 for a_i -> t) with ``W = m * max(r) + 1``: any flow of
    lower cost beats any flow of higher cost, ties go to the lower priority sum.

    Args:
        m: nodes of graph 0.
        n: nodes of graph 1.
        costs: rounded cost per candidate edge (i, j).
        r: tie-break priorities `[m, n]` (:func:`tiebreak_priority`).
        c_unmatched: rounded cost of the unmatched edge.
        cap_max: capacity of the nodes of graph 1, None = unlimited.
    """
    out = np.full(m, -1, dtype=np.int64)
    if m == 0:
        return out
    w = m * int(r.max() if r.size else 0) + 1
    g = nx.DiGraph()
    g.add_node("s", demand=-m)
    g.add_node("t", demand=m)
    for i in range(m):
        g.add_edge("s", ("a", i), capacity=1, weight=0)
        g.add_edge(("a", i), "t", capacity=1, weight=c_unmatched * w)
    for j in range(n):
        if cap_max is None:
            g.add_edge(("b", j), "t", weight=0)
        else:
            g.add_edge(("b", j), "t", capacity=cap_max, weight=0)
    for (i, j), c in costs.items():
        g.add_edge(("a", i), ("b", j), capacity=1, weight=c * w + int(r[i, j]))
    _, flow = nx.network_simplex(g)
    for i, j in costs:
        if flow[("a", i)][("b", j)] == 1:
            out[i] = j
    return out


def mcf_networkx(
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
    """Iterative min-cost flow of one problem, solved with networkx (reference).

    Args:
        P: match probabilities `[M, N]` (no dustbin).
        pos0: positions of graph 0 `[M, 3]`.
        pos1: positions of graph 1 `[N, 3]`.
        tau: minimal score of a candidate edge.
        k: candidate edges per row (Top-K of the row, stable: ties -> lower index).
        c_unmatched: cost of leaving a node of graph 0 unmatched.
        lam: weight of the geometry penalty.
        max_iter: maximal number of flow solves.
        cap_max: units a node of graph 1 can take; None = unlimited.

    Returns:
        matches0 `[M]` int64: index into graph 1 or -1.
    """
    check_params(tau, k, max_iter, cap_max, lam)
    p = np.asarray(P, dtype=np.float64).tolist()
    m = len(p)
    n = int(np.asarray(P).shape[1]) if np.asarray(P).ndim == 2 else 0
    a = np.asarray(pos0, dtype=np.float64).reshape(m, 3).tolist()
    b = np.asarray(pos1, dtype=np.float64).reshape(n, 3).tolist()

    def dist(u: list[float], v: list[float]) -> float:
        dx, dy, dz = u[0] - v[0], u[1] - v[1], u[2] - v[2]
        return math.sqrt(dx * dx + dy * dy + dz * dz)

    d0 = [[dist(a[i], a[q]) for q in range(m)] for i in range(m)]
    d1 = [[dist(b[j], b[q]) for q in range(n)] for j in range(n)]
    # C = {(i, j) : P[i, j] >= tau and j in Top-K(i)}
    cand: list[list[int]] = []
    for i in range(m):
        top = sorted(range(n), key=lambda j: (-p[i][j], j))[:k]
        cand.append([j for j in top if p[i][j] >= tau])
    nlogp = [[-math.log(min(max(x, P_EPS), 1.0)) for x in row] for row in p]
    r = tiebreak_priority(m, n)
    c_unm = round(c_unmatched * COST_SCALE)

    def cost(i: int, j: int, matches: list[int]) -> int:
        pen = 0.0  # max over the matches (q, l) of `matches`, q != i
        for q in range(m):
            ell = matches[q]
            if q != i and ell != -1:
                pen = max(pen, abs(d0[i][q] - d1[j][ell]))
        return round((nlogp[i][j] + lam * pen) * COST_SCALE)

    def objective(matches: list[int]) -> int:
        # a state's own cost: its penalty taken against itself
        return sum(
            c_unm if j == -1 else cost(i, j, matches) for i, j in enumerate(matches)
        )

    history = [[-1] * m]
    for _ in range(max_iter):
        prev = history[-1]
        costs = {(i, j): cost(i, j, prev) for i in range(m) for j in cand[i]}
        new = solve_flow_networkx(m, n, costs, r, c_unm, cap_max).tolist()
        if new in history:  # converged (new == prev) or a cycle: stop
            cycle = history[history.index(new) :]
            scores = [objective(state) for state in cycle]
            return np.asarray(cycle[scores.index(min(scores))], dtype=np.int64)
        history.append(new)
    return np.asarray(history[-1], dtype=np.int64)
