"""Geometric verification of candidate correspondences: a rigid transform fitted by
RANSAC to the candidates' node centres, then re-association around it.

M/N: nodes of graph A (0) / B (1), C: candidate correspondences.

1. The rigid transform B<-A is fitted to the candidates' node centres by RANSAC over
   minimal 3-point sets with a least-squares (Kabsch) refit on the inliers
   (:func:`sga.geometry.rigid.ransac_rigid`, inlier distance `inlier_threshold`).
2. Re-association: every node of A, moved by the transform, takes the nearest node
   of B within `inlier_threshold` whose feature cosine is at least
   `min_similarity` (or none); many-to-one is allowed, as in ScanNet-SG. The
   transform is refitted (Kabsch) on these matches and the association repeated
   until it no longer changes (at most `refits` times).
"""

from __future__ import annotations

import numpy as np

from sga.geometry.rigid import apply, kabsch, ransac_rigid

INLIER_THRESHOLD = 0.2  # metres: RANSAC inlier distance and association radius
MIN_SIMILARITY = 0.5  # feature cosine a re-associated match needs
RANSAC_ITERATIONS = 1000  # minimal samples


def reassociate(
    pos0: np.ndarray,
    pos1: np.ndarray,
    T: np.ndarray,
    sim: np.ndarray,
    radius: float,
    min_similarity: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest node of B within `radius` of each moved node of A, similarity-gated.

    Pairs within `radius` come from a k-d tree, so memory grows with the number
    of such pairs, not with M x N. Ties in distance go to the lower index of B.

    Args:
        pos0: `[M, 3]` node centres of A.
        pos1: `[N, 3]` node centres of B.
        T: `[4, 4]` transform B<-A.
        sim: `[M, N]` feature similarity; pairs below `min_similarity` are no
            candidates.
        radius: largest distance of a match.
        min_similarity: smallest similarity of a match.

    Returns:
        matches0 `[M]` long (-1 = none) and distance `[M]` (NaN = none).
    """
    from scipy.spatial import cKDTree

    m = len(pos0)
    out = np.full(m, -1, dtype=np.int64)
    dist = np.full(m, np.nan)
    if m == 0 or len(pos1) == 0:
        return out, dist
    moved = apply(T, pos0)
    pairs = cKDTree(moved).sparse_distance_matrix(
        cKDTree(pos1), radius, output_type="ndarray"
    )  # (i, j, v) with v <= radius
    i, j = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
    d = np.linalg.norm(moved[i] - pos1[j], axis=1)  # exact, as the dense form
    keep = (d < radius) & (sim[i, j] >= min_similarity)
    i, j, d = i[keep], j[keep], d[keep]
    order = np.lexsort((j, d, i))  # per i: nearest first, then the lower j
    i, j, d = i[order], j[order], d[order]
    first = np.r_[True, i[1:] != i[:-1]] if len(i) else np.zeros(0, dtype=bool)
    out[i[first]], dist[i[first]] = j[first], d[first]
    return out, dist


def verify(
    pos0: np.ndarray,
    pos1: np.ndarray,
    candidates: np.ndarray,
    sim: np.ndarray,
    inlier_threshold: float = INLIER_THRESHOLD,
    min_similarity: float = MIN_SIMILARITY,
    iterations: int = RANSAC_ITERATIONS,
    seed: int = 0,
    refits: int = 5,
) -> tuple[np.ndarray | None, int, np.ndarray, np.ndarray]:
    """RANSAC + Kabsch on candidate centres, then re-association (module docstring).

    Returns:
        (transform `[4, 4]` or None, RANSAC inliers, matches0 `[M]`, distance `[M]`).
    """
    m = len(pos0)
    if len(candidates) < 3:
        return None, 0, np.full(m, -1, np.int64), np.full(m, np.nan)
    i, j = candidates[:, 0], candidates[:, 1]
    fit = ransac_rigid(pos0[i], pos1[j], inlier_threshold, iterations, seed)
    if fit.num_inliers < 3:
        return None, fit.num_inliers, np.full(m, -1, np.int64), np.full(m, np.nan)
    T = fit.transformation
    matches0, dist = reassociate(pos0, pos1, T, sim, inlier_threshold, min_similarity)
    for _ in range(refits):  # refit on the associations until they settle
        ok = matches0 >= 0
        if ok.sum() < 3:
            break
        T_new = kabsch(pos0[ok], pos1[matches0[ok]])
        m_new, d_new = reassociate(
            pos0, pos1, T_new, sim, inlier_threshold, min_similarity
        )
        if (m_new >= 0).sum() < ok.sum():
            break  # the refit lost matches: keep the previous solution
        stable = np.array_equal(m_new, matches0)
        T, matches0, dist = T_new, m_new, d_new
        if stable:
            break
    return T, fit.num_inliers, matches0, dist
