"""Geometric verification of candidate correspondences that respects partial
observations. M/N: nodes of graph A (0) / B (1), C: candidate correspondences.

A node's centre is the centre of its observed box. An object seen only in part
moves its box centre by up to about half its size between two observations (the
centre of a partial view lies inside the full box), so one fixed inlier radius
either rejects the large, partly seen objects or accepts anything near the small
ones. Each candidate (i, j) therefore gets its own tolerance

    e_ij = base + beta * max(r_i, r_j),   r = half the box diagonal,

and verification runs in three steps (ROMAN/CLIPPER-style, written here from the
papers' descriptions):

1. **Pairwise consistency.** Two candidates (i, j) and (k, l) with i != k and
   j != l are consistent when the distance between the two objects is preserved,
   ``| |p_i - p_k| - |q_j - q_l| | <= e_ij + e_kl``. A rigid motion preserves
   every distance, so the correct matches form a clique of this graph.
2. **Maximum consistent set.** The leading eigenvector of the score-weighted
   consistency matrix ranks the candidates (spectral matching); a greedy pass in
   that order, started from each of the best few candidates, keeps a candidate
   when it is consistent with all kept ones; the heaviest clique wins.
3. **Robust pose.** Kabsch on the clique weighted by ``1 / e^2``, refined by
   graduated non-convexity with a truncated least-squares cost (GNC-TLS, Yang et
   al. 2020) whose truncation is each match's own tolerance.

Nodes of the room's structure (walls, floor, ceiling: `structural0`) are seen in
pieces whose box centre says where the visible piece is, so they stay out of the
consistency graph and their matches are not judged. The matcher's other matches
are then judged against the pose: within `keep_factor`
tolerances a match is ``"verified"``; beyond but within `reject_factor`
tolerances (twice that for a match scoring at least `keep_score`) it is
``"kept"``: the pose does not confirm it but does not contradict it either, so a
good match is not dropped because a centre-based pose is uncertain; the rest are
rejected. Nodes of A
left without a match are re-associated (``"reassociated"``): the nearest node of
B within the node's tolerance whose feature cosine is at least `min_similarity`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sga.geometry.consistency import best_hypothesis, chance_consistent
from sga.geometry.rigid import apply, kabsch, kabsch_upright

INLIER_THRESHOLD = 0.2  # metres: the tolerance `base` of a point-like object
EXTENT_FACTOR = 0.5  # beta: share of the half box diagonal a centre may move
MIN_SIMILARITY = 0.5  # feature cosine a re-associated match needs
KEEP_SCORE = 0.8  # a model match this confident gets twice the room to be kept
KEEP_FACTOR = 1.0  # tolerances within which a match agrees with the pose
REJECT_FACTOR = 3.0  # tolerances beyond which even a confident match is dropped
MAX_CANDIDATES = 600  # candidates in the consistency graph (highest scores first)
STATUSES = ("verified", "kept", "reassociated", "unverified")
#: "same place" needs a consistent set this many times the chance level ...
SAME_PLACE_CHANCE_FACTOR = 2.0
#: ... and this many matches above it ...
SAME_PLACE_CHANCE_MARGIN = 2
#: ... and this share of the smaller graph's nodes agreeing with the pose
SAME_PLACE_MIN_CONFIDENCE = 0.15
#: a graph this small cannot say "not the same place": the answer is unsure
SAME_PLACE_MIN_NODES = 3
#: "same place" needs at least this many consistent matches (3 fix a pose, a
#: 4th checks it: with 3, a frame of 3 objects matched against several maps
#: found a chance triple in a wrong room; bench_relocalize.py)
SAME_PLACE_MIN_CONSISTENT = 4


@dataclass
class Verification:
    """Result of :func:`verify`.

    Attributes:
        transformation: `[4, 4]` B<-A, or None when no consistent set of 3 exists.
        matches0: `[M]` final matches (-1 = none).
        status: `[M]` object array, one of :data:`STATUSES` per match ("" for none).
        distance: `[M]` residual |T p_i - q_j| of each match (NaN = none / no pose).
        tolerance: `[M]` the match's tolerance e_ij (NaN = none).
        consistent: `[K, 2]` the maximum consistent set (i, j).
        chance: the consistent set chance gives these candidates
            (:func:`~sga.geometry.consistency.chance_consistent`).
    """

    transformation: np.ndarray | None
    matches0: np.ndarray
    status: np.ndarray
    distance: np.ndarray
    tolerance: np.ndarray
    consistent: np.ndarray
    chance: int = 0


def half_diagonals(size: np.ndarray) -> np.ndarray:
    """Half the box diagonal `[N]` of box sizes `[N, 3]` (metres)."""
    return 0.5 * np.linalg.norm(np.asarray(size, dtype=np.float64), axis=1)


def tolerances(
    r0: np.ndarray, r1: np.ndarray, pairs: np.ndarray, base: float, beta: float
) -> np.ndarray:
    """e_ij `[C]` of candidate pairs `[C, 2]` (module docstring)."""
    return base + beta * np.maximum(r0[pairs[:, 0]], r1[pairs[:, 1]])


def gnc_tls_pose(
    src: np.ndarray,
    dst: np.ndarray,
    tol: np.ndarray,
    iterations: int = 100,
    mu_factor: float = 1.4,
    upright: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Robust rigid fit `[4, 4]` and inlier mask `[C]` by GNC-TLS (step 3).

    The cost of a correspondence is ``min(r^2, tol^2)``. Graduated non-convexity
    (Yang et al. 2020) starts from a convex surrogate (small mu, from the largest
    residual of the weighted Kabsch fit) and raises mu by `mu_factor` per
    iteration towards the truncated cost, re-weighting by the closed-form TLS
    weights each time; Kabsch weights also carry ``1 / tol^2``, so large,
    uncertain objects count less. `upright`: yaw and translation only
    (:func:`sga.geometry.rigid.kabsch_upright`).
    """
    kabsch_ = kabsch_upright if upright else kabsch
    prior = 1.0 / tol**2
    T = kabsch_(src, dst, prior)
    c2 = tol**2
    r2 = ((apply(T, src) - dst) ** 2).sum(1)
    ratio = float(np.max(r2 / c2))
    if ratio <= 1.0:  # every residual within its tolerance: least squares is TLS
        return T, np.ones(len(src), dtype=bool)
    mu = 1.0 / (2.0 * ratio - 1.0)
    w = np.ones(len(src))
    for _ in range(iterations):
        lo, hi = mu / (mu + 1) * c2, (mu + 1) / mu * c2
        w_new = np.where(r2 <= lo, 1.0, 0.0)
        mid = (r2 > lo) & (r2 < hi)
        w_new[mid] = np.sqrt(c2[mid] * mu * (mu + 1) / r2[mid]) - mu
        if (w_new > 0).sum() < 3:
            break
        w = w_new
        T = kabsch_(src, dst, w * prior)
        r2 = ((apply(T, src) - dst) ** 2).sum(1)
        if np.all((w == 0) | (w == 1)) and mu > 1.0:
            break  # binary weights: the truncated cost is reached
        mu *= mu_factor
    return T, r2 <= c2


def reassociate(
    moved: np.ndarray,
    pos1: np.ndarray,
    radius: np.ndarray,
    sim: np.ndarray,
    min_similarity: float,
    rows: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest node of B within each node's own radius, similarity-gated.

    Args:
        moved: `[M, 3]` node centres of A already moved into B's frame.
        pos1: `[N, 3]` node centres of B.
        radius: `[M]` largest distance of each node's match (inclusive).
        sim: `[M, N]` feature similarity; pairs below `min_similarity` are none.
        min_similarity: smallest similarity of a match.
        rows: the nodes of A to associate; None = all.

    Returns:
        matches `[R]` (-1 = none) and distances `[R]` (NaN = none) of `rows`.
        Ties in distance go to the lower index of B. A k-d tree finds the
        nodes within each radius, so memory grows with those, not with M x N.
    """
    from scipy.spatial import cKDTree

    rows = np.arange(len(moved)) if rows is None else np.asarray(rows, np.int64)
    out = np.full(len(rows), -1, dtype=np.int64)
    dist = np.full(len(rows), np.nan)
    if len(rows) == 0 or len(pos1) == 0:
        return out, dist
    near = cKDTree(pos1).query_ball_point(moved[rows], radius[rows])
    for k, i in enumerate(rows):
        js = np.asarray(near[k], dtype=np.int64)
        if len(js) == 0:
            continue
        d = np.linalg.norm(pos1[js] - moved[i], axis=1)
        keep = (d <= radius[i]) & (sim[i, js] >= min_similarity)
        js, d = js[keep], d[keep]
        if len(js) == 0:
            continue
        best = np.lexsort((js, d))[0]  # nearest, then the lower index
        out[k], dist[k] = js[best], d[best]
    return out, dist


def verify(
    pos0: np.ndarray,
    pos1: np.ndarray,
    size0: np.ndarray,
    size1: np.ndarray,
    candidates: np.ndarray,
    candidate_scores: np.ndarray,
    model_matches0: np.ndarray,
    model_scores: np.ndarray,
    sim: np.ndarray,
    *,
    base: float = INLIER_THRESHOLD,
    beta: float = EXTENT_FACTOR,
    min_similarity: float = MIN_SIMILARITY,
    keep_score: float = KEEP_SCORE,
    keep_factor: float = KEEP_FACTOR,
    reject_factor: float = REJECT_FACTOR,
    max_candidates: int = MAX_CANDIDATES,
    structural0: np.ndarray | None = None,
    upright: bool = False,
) -> Verification:
    """Verify candidates and model matches (module docstring).

    Args:
        pos0: `[M, 3]` node centres of A; pos1: `[N, 3]` of B (metres).
        size0: `[M, 3]` box sizes of A; size1: `[N, 3]` of B.
        candidates: `[C, 2]` (i, j) candidate correspondences.
        candidate_scores: `[C]` their scores (higher = more likely).
        model_matches0: `[M]` the matcher's own matches (-1 = none).
        model_scores: `[M]` their scores (NaN where none).
        sim: `[M, N]` feature cosine (re-association gate).
        base: tolerance of a point-like object (metres).
        beta: share of the half box diagonal added to the tolerance.
        min_similarity: smallest cosine of a re-associated match.
        keep_score: model matches at least this confident get twice the room
            (`reject_factor`) before the pose rejects them.
        keep_factor: tolerances within which a match agrees with the pose.
        reject_factor: tolerances beyond which any match is dropped.
        max_candidates: candidates of the consistency graph (best scores first).
        structural0: `[M]` bool, nodes of A whose centre does not locate the
            object (walls, floor, ceiling seen in pieces:
            :data:`sga.geometry.labels.STRUCTURE_LABELS`). They take no part in
            the consistency graph, and their model matches are kept unjudged
            (``"unverified"``), never re-associated.
        upright: the two frames share their z (gravity) axis: consistency
            tests horizontal distances and height differences apart, and the
            pose is a yaw and a translation.
    """
    m = len(pos0)
    pos0 = np.asarray(pos0, np.float64)
    pos1 = np.asarray(pos1, np.float64)
    r0, r1 = half_diagonals(size0), half_diagonals(size1)
    none = np.full(m, np.nan)
    cand = np.asarray(candidates, np.int64).reshape(-1, 2)
    cs = np.asarray(candidate_scores, np.float64).reshape(-1)
    stuff = np.zeros(m, bool) if structural0 is None else np.asarray(structural0, bool)
    cand, cs = cand[~stuff[cand[:, 0]]], cs[~stuff[cand[:, 0]]]
    if len(cand) > max_candidates:
        keep = np.lexsort((np.arange(len(cs)), -cs))[:max_candidates]
        cand, cs = cand[np.sort(keep)], cs[np.sort(keep)]
    tol_c = tolerances(r0, r1, cand, base, beta)
    clique = best_hypothesis(pos0, pos1, cand, tol_c, cs, upright)
    consistent = cand[clique]
    chance = chance_consistent(pos0, pos1, cand, tol_c, cs, upright)
    status = np.full(m, "", dtype=object)
    model = np.asarray(model_matches0, np.int64)
    has = np.flatnonzero(model >= 0)
    if len(clique) < 3:  # no pose: the matcher's matches, unverified
        status[has] = "unverified"
        tol = none.copy()
        tol[has] = tolerances(r0, r1, np.stack([has, model[has]], 1), base, beta)
        return Verification(
            None, model.copy(), status, none.copy(), tol, consistent, chance
        )
    T, _ = gnc_tls_pose(
        pos0[consistent[:, 0]], pos1[consistent[:, 1]], tol_c[clique], upright=upright
    )
    moved = apply(T, pos0)
    # the geometric choice of every node: nearest similar B node within tolerance
    radius = base + beta * r0  # the B node's size is not known before the search
    geo, geo_d = reassociate(moved, pos1, radius, sim, min_similarity)
    out = np.full(m, -1, dtype=np.int64)
    dist, tol = none.copy(), none.copy()
    unjudged = has[stuff[has]]
    out[unjudged], status[unjudged] = model[unjudged], "unverified"
    has = has[~stuff[has]]
    if len(has):
        pairs = np.stack([has, model[has]], 1)
        e = tolerances(r0, r1, pairs, base, beta)
        d = np.linalg.norm(moved[has] - pos1[model[has]], axis=1)
        # a clearly nearer similar node (by more than a point's tolerance) wins
        nearer = (geo[has] >= 0) & (geo[has] != model[has]) & (geo_d[has] + base < d)
        ok = (d <= keep_factor * e) & ~nearer
        # not confirmed, not contradicted: kept (a confident match gets twice
        # the room before the pose is taken to contradict it)
        sure = np.asarray(model_scores)[has] >= keep_score
        kept = ~ok & ~nearer & (d <= reject_factor * e * np.where(sure, 2.0, 1.0))
        for sel, name in ((ok, "verified"), (kept, "kept")):
            out[has[sel]] = model[has[sel]]
            status[has[sel]] = name
            dist[has[sel]], tol[has[sel]] = d[sel], e[sel]
    # a node the matcher left unmatched (or whose match fell) takes its geometric
    # choice unless that node of B is already some kept match's partner
    taken = np.zeros(len(pos1), dtype=bool)
    taken[out[out >= 0]] = True
    rows = np.flatnonzero((out < 0) & (geo >= 0) & ~stuff)
    rows = rows[~taken[geo[rows]]]
    out[rows], dist[rows] = geo[rows], geo_d[rows]
    status[rows] = "reassociated"
    if len(rows):
        tol[rows] = tolerances(r0, r1, np.stack([rows, geo[rows]], 1), base, beta)
    return Verification(T, out, status, dist, tol, consistent, chance)


def place_decision(
    num_consistent: int,
    chance: int,
    status: np.ndarray,
    num0: int,
    num1: int,
) -> tuple[float, bool | None]:
    """(confidence, same_place) of a verification; same_place is True, False or
    None ("unsure": the graphs do not hold the information to tell).

    The confidence is the share of the smaller graph's nodes whose final match
    agrees with the pose (``"verified"`` or ``"reassociated"``; 0 without a
    pose). The decision weighs the maximum consistent set `num_consistent`
    against the one chance gives the same candidates (`chance`,
    :func:`~sga.geometry.consistency.chance_consistent`), which grows with
    repeated labels and loose tolerances and shrinks with distinctive objects:

    - **same** when the consistent set is at least
      :data:`SAME_PLACE_CHANCE_FACTOR` times the chance level, at least
      :data:`SAME_PLACE_CHANCE_MARGIN` above it and at least
      :data:`SAME_PLACE_MIN_CONSISTENT` (four distinctive objects can carry a
      pose), and the confidence is at least
      :data:`SAME_PLACE_MIN_CONFIDENCE`;
    - **unsure** when a pose exists and its set is larger than chance's, when
      the smaller graph has at most :data:`SAME_PLACE_MIN_NODES` nodes, or when
      it has fewer nodes than "same" needs (7 objects of three labels against 27
      whose chance level is 6: not even all 7 matched could tell);
    - **not the same** otherwise.

    Measured by ``bench/bench_same_place.py`` (docs/benchmark-results.md):
    negatives (Hydra graphs against other houses and synthetic rooms, synthetic
    rooms against each other) reach at most 1.75x chance; positives (two Hydra
    runs of one apartment with a checkpoint, a Hydra DSG against its house's
    annotation, partial rescans of a real scan) 2x and more.
    """
    n = min(num0, num1)
    if num_consistent < 3 or n == 0:
        return 0.0, None if n <= SAME_PLACE_MIN_NODES else False
    agree = np.isin(np.asarray(status), ("verified", "reassociated")).sum()
    confidence = min(float(agree) / n, 1.0)
    need = max(
        SAME_PLACE_MIN_CONSISTENT,
        SAME_PLACE_CHANCE_FACTOR * chance,
        chance + SAME_PLACE_CHANCE_MARGIN,
    )
    if num_consistent >= need and confidence >= SAME_PLACE_MIN_CONFIDENCE:
        return confidence, True
    if num_consistent > chance or n <= SAME_PLACE_MIN_NODES or need > n:
        return confidence, None  # need > n: not even a full match could tell
    return confidence, False
