"""The consistency graph of candidate correspondences and its cliques (steps 1 and
2 of :mod:`sga.geometry.verification`), the pose hypotheses they give, and the
consistent set chance alone gives the same candidates. C: candidates.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Callable

import numpy as np

from sga.geometry.rigid import kabsch_batch

GREEDY_STARTS = 32  # greedy cliques tried, from the best-ranked candidates
CHANCE_ROUNDS = 3  # shuffles of B that measure the chance consistent set ...
CHANCE_SMALL = 100  # ... four times as many below this many candidates (cheap)
CHANCE_STARTS = 8  # greedy cliques tried per shuffle
EIGH_MAX = 200  # consistency graphs up to this size get their eigenvector by eigh


def consistency(
    pos0: np.ndarray,
    pos1: np.ndarray,
    pairs: np.ndarray,
    tol: np.ndarray,
    upright: bool = False,
    perms: np.ndarray | None = None,
) -> np.ndarray:
    """Pairwise consistency `[C, C]` bool of candidates `[C, 2]` (step 1).

    `upright`: the frames share their z (gravity) axis, so a motion keeps the
    horizontal distance and the height difference of two objects apart, a
    much stronger test than their distance alone. `pos1` may carry leading
    batch dimensions `[..., N, 3]` (several placements of B's nodes at once):
    the result is then `[..., C, C]`. `perms` `[R, N]`: B's nodes shuffled `R`
    times (the placements ``pos1[perms]``, :func:`chance_consistent`, with a
    `pos1` of `[N, 3]`), read from the distances of B's nodes computed once
    where that is less work: `[R, C, C]`.
    """
    i, j = pairs[:, 0], pairs[:, 1]
    e = tol[:, None] + tol[None]
    ok = (i[:, None] != i[None]) & (j[:, None] != j[None])
    a = _pair_distances(pos0, i, upright)
    if perms is not None:  # B's distances once, unless that is more work
        index = perms[:, j]  # [R, C]
        if len(np.unique(index)) ** 2 < index.size * len(j):
            b = _pair_distances(pos1, index, upright)
        else:  # a few candidates against a large B: each shuffle's own
            b = _distances(pos1[index], upright)
    elif pos1.ndim == 2:
        b = _pair_distances(pos1, j, upright)
    else:  # placements of their own
        b = _distances(pos1[..., j, :], upright)
    for x, y in zip(a, b, strict=True):
        ok = ok & (np.abs(x - y) <= e)
    return ok


def _distances(p: np.ndarray, upright: bool) -> tuple[np.ndarray, ...]:
    """The distances `[..., C, C]` between points `[..., C, 3]` that a motion
    keeps: their distance, or (upright) their horizontal distance and signed
    height difference."""
    if upright:
        h = np.linalg.norm(p[..., :, None, :2] - p[..., None, :, :2], axis=-1)
        return h, p[..., :, None, 2] - p[..., None, :, 2]
    return (np.linalg.norm(p[..., :, None, :] - p[..., None, :, :], axis=-1),)


def _pair_distances(
    pos: np.ndarray, index: np.ndarray, upright: bool
) -> tuple[np.ndarray, ...]:
    """:func:`_distances` of ``pos[index]`` `[..., C]`, computed once per
    distinct node and gathered (the same numbers, without a candidate's node
    repeated in every pair or every shuffle)."""
    nodes, inv = np.unique(index, return_inverse=True)
    inv = inv.reshape(index.shape)
    return tuple(
        d[inv[..., :, None], inv[..., None, :]] for d in _distances(pos[nodes], upright)
    )


def consistent_sets(
    ok: np.ndarray, scores: np.ndarray, starts: int = GREEDY_STARTS
) -> list[np.ndarray]:
    """Cliques of the consistency graph `ok` `[C, C]` (step 2), heaviest first.

    The leading eigenvector of the score-weighted consistency matrix ranks the
    candidates; from each of the `starts` best-ranked ones, a greedy pass in
    that order keeps a candidate when it is consistent with all kept ones. Each
    distinct clique is returned once (sorted candidate indices).
    """
    if len(ok) == 0:
        return [np.zeros(0, dtype=np.int64)]
    w = np.clip(np.asarray(scores, dtype=np.float64), 1e-6, None)
    return _greedy_cliques(ok, w, _perron(ok, w)[0], starts)


def _top_eigenvector(m: np.ndarray) -> np.ndarray:
    """|v| `[C]` of the largest eigenvalue of the symmetric `m` `[C, C]`: LAPACK's
    MRRR for that one vector (2-3x faster than all of them from 20 candidates
    up; equal to 1e-15 where that eigenvalue is simple, a repeated one has no
    unique vector), or all of them where it fails."""
    from scipy.linalg.lapack import dsyevr

    c = len(m)
    _, v, _, _, info = dsyevr(m, range="I", il=c, iu=c, compute_v=1)
    return np.abs(v[:, 0] if info == 0 else np.linalg.eigh(m)[1][:, -1])


def _perron(ok: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The leading eigenvectors `[R, C]` (>= 0) of the score-weighted
    consistency matrices of `ok` `[C, C]` or `[R, C, C]`."""
    ok = ok.reshape(-1, *ok.shape[-2:])
    c = ok.shape[-1]
    a = ok * np.sqrt(w[:, None] * w[None])
    a[:, np.arange(c), np.arange(c)] = w
    if c <= EIGH_MAX:  # LAPACK: faster than iterating on a small matrix
        return np.stack([_top_eigenvector(m) for m in a])  # the Perron vectors
    out = []
    for m in a:
        u = np.full(c, 1.0 / np.sqrt(c))
        for _ in range(100):  # power iteration: a >= 0, so u stays >= 0
            v = m @ u
            norm = np.linalg.norm(v)
            if norm == 0:
                break
            v /= norm
            if np.abs(v - u).max() < 1e-9:
                u = v
                break
            u = v
        out.append(u)
    return np.stack(out)


def _greedy_walks(ok: np.ndarray, order: np.ndarray, starts: int) -> np.ndarray:
    """`[S, C]` bool: the greedy clique of `ok` `[C, C]` from each of the first
    `starts` candidates of `order`; a walk takes, in `order`, every candidate
    consistent with all that it has taken (plain loops, for numba:
    :func:`_compiled_walks`)."""
    c = ok.shape[0]
    out = np.zeros((starts, c), dtype=np.bool_)
    member = np.empty(c, dtype=np.bool_)  # consistent with every one taken
    for a in range(starts):
        s = order[a]
        out[a, s] = True
        for v in range(c):
            member[v] = ok[s, v]
        for t in order:
            if member[t]:
                out[a, t] = True
                for v in range(c):
                    member[v] = member[v] and ok[t, v]
    return out


def _numpy_walks(ok: np.ndarray, order: np.ndarray, starts: int) -> np.ndarray:
    """:func:`_greedy_walks` with numpy's row operations (no compilation)."""
    out = np.zeros((starts, len(ok)), dtype=bool)
    for a, s in enumerate(order[:starts]):
        out[a, s] = True
        member = ok[s].copy()
        for t in order[member[order]]:
            if member[t]:
                out[a, t] = True
                member &= ok[t]
    return out


#: greedy clique searches walked with numpy before numba compiles the walk: a
#: one-shot alignment (a few dozen) never pays numba's import and load (0.3 s),
#: a stream of frames soon runs compiled
COMPILE_AFTER = 200


@functools.cache
def _compiled_walks() -> Callable[[np.ndarray, np.ndarray, int], np.ndarray]:
    """:func:`_greedy_walks` compiled by numba (numpy's walk without numba)."""
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a dependency; kept optional
        return _numpy_walks
    return numba.njit(cache=True, nogil=True)(_greedy_walks)


_calls = itertools.count()  # clique searches so far (COMPILE_AFTER)


def _greedy_cliques(
    ok: np.ndarray, w: np.ndarray, u: np.ndarray, starts: int
) -> list[np.ndarray]:
    """The distinct greedy cliques of `ok` `[C, C]` from the `starts` best
    candidates by `u` `[C]`, heaviest first (:func:`consistent_sets`)."""
    c = len(ok)
    order = np.lexsort((np.arange(c), -np.round(u, 12)))  # ties by index
    walk = _compiled_walks() if next(_calls) >= COMPILE_AFTER else _numpy_walks
    walks = walk(np.ascontiguousarray(ok), order, min(max(1, starts), c))
    found: dict[tuple[int, ...], float] = {}
    seen: set[bytes] = set()
    for taken in walks:
        if (row := taken.tobytes()) in seen:  # walks often meet one clique
            continue
        seen.add(row)
        key = tuple(np.flatnonzero(taken).tolist())
        found[key] = float(w[list(key)].sum())
    ranked = sorted(found.items(), key=lambda kv: (-kv[1], kv[0]))
    return [np.array(k, dtype=np.int64) for k, _ in ranked]


def max_consistent_set(
    ok: np.ndarray, scores: np.ndarray, starts: int = GREEDY_STARTS
) -> np.ndarray:
    """Indices of the heaviest clique of :func:`consistent_sets`."""
    return consistent_sets(ok, scores, starts)[0]


def support(
    T: np.ndarray,
    pos0: np.ndarray,
    pos1: np.ndarray,
    pairs: np.ndarray,
    tol: np.ndarray,
) -> np.ndarray:
    """How well each pose `[K, 4, 4]` explains the candidates `[K]`: each node of
    A scores its best candidate by the truncated quadratic ``max(0, 1 - (r /
    e)^2)`` (MSAC), summed over the nodes of A."""
    moved = pos0[pairs[:, 0]] @ T[:, :3, :3].transpose(0, 2, 1) + T[:, None, :3, 3]
    r = np.linalg.norm(moved - pos1[pairs[:, 1]], axis=-1)  # [K, C]
    s = np.clip(1.0 - (r / tol) ** 2, 0.0, None)
    best = np.zeros((len(T), len(pos0)))
    np.maximum.at(best, (np.arange(len(T))[:, None], pairs[:, 0][None]), s)
    return best.sum(axis=1)


def best_hypothesis(
    pos0: np.ndarray,
    pos1: np.ndarray,
    pairs: np.ndarray,
    tol: np.ndarray,
    scores: np.ndarray,
    upright: bool = False,
    starts: int = GREEDY_STARTS,
) -> np.ndarray:
    """The clique (candidate indices) whose pose best explains all candidates.

    The heaviest clique is not always the right one: with objects named by
    labels alone, a chance set of chairs and tables can agree in distances as
    well as the true one. Every clique of :func:`consistent_sets` with at least
    3 members fits a pose (weighted Kabsch), scored by :func:`support` over all
    candidates; ties go to the heavier clique.
    """
    ok = consistency(pos0, pos1, pairs, tol, upright)
    sets = consistent_sets(ok, scores, starts)
    fitted = [c for c in sets if len(c) >= 3]
    if not fitted:
        return sets[0]
    # every clique's weighted fit at once, padded with zero weights: [K, L]
    lengths = np.array([len(c) for c in fitted])
    index = np.zeros((len(fitted), lengths.max()), dtype=np.int64)
    real = np.arange(index.shape[1]) < lengths[:, None]
    index[real] = np.concatenate(fitted)
    w = np.where(real, 1.0 / tol[index] ** 2, 0.0)
    poses = kabsch_batch(pos0[pairs[index, 0]], pos1[pairs[index, 1]], w, upright)
    scores = support(poses, pos0, pos1, pairs, tol)  # all at once
    best, best_score = sets[0], -1.0
    for c, score in zip(fitted, scores.tolist(), strict=True):
        if score > best_score + 1e-9:
            best, best_score = c, score
    return best


def chance_consistent(
    pos0: np.ndarray,
    pos1: np.ndarray,
    pairs: np.ndarray,
    tol: np.ndarray,
    scores: np.ndarray,
    upright: bool = False,
    rounds: int = CHANCE_ROUNDS,
    starts: int = CHANCE_STARTS,
) -> int:
    """The consistent set that chance alone gives these candidates: the largest
    clique found when B's node centres are shuffled among B's nodes (`rounds`
    seeded permutations, four times as many below :data:`CHANCE_SMALL`
    candidates, where a few shuffles would miss chance's larger sets), so that
    every candidate keeps its labels, score and tolerance but no geometry
    relates the two graphs.

    Labels alone decide how many candidates there are, and box sizes how loose
    the test is: 7 objects of three labels against 27 can agree by chance on 4
    or 5 matches, 65 distinctive objects hardly on 3. This is the level a true
    consistent set must clear (:func:`place_decision`).
    """
    if len(pairs) < 3 or len(pos1) < 2:
        return 0
    rng = np.random.default_rng([len(pos0), len(pos1), len(pairs)])
    n = rounds * (4 if len(pairs) < CHANCE_SMALL else 1)
    perms = np.stack([rng.permutation(len(pos1)) for _ in range(n)])  # [R, N]
    ok = consistency(pos0, pos1, pairs, tol, upright, perms)  # [R, C, C], at once
    w = np.clip(np.asarray(scores, dtype=np.float64), 1e-6, None)
    u = _perron(ok, w)
    return max(len(_greedy_cliques(ok[r], w, u[r], starts)[0]) for r in range(n))
