"""Rigid fits of point correspondences: Kabsch/Umeyama and RANSAC. C: correspondences.

All transforms map source onto target: `x_target = R @ x_source + t`, returned as
4x4 float64 matrices `T = [[R, t], [0, 1]]`. Pure numpy (no open3d), so the
alignment of two scene graphs' node centres stays cheap.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from sga.data.errors import DataError


def _centred(
    source: np.ndarray, target: np.ndarray, weights: np.ndarray | None
) -> tuple[np.ndarray, ...] | None:
    """(source, target, normalised weights, weighted centroids) of a fit, or None
    without points.

    Raises:
        DataError: source and target of different lengths.
    """
    s = np.asarray(source, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(target, dtype=np.float64).reshape(-1, 3)
    if s.shape != t.shape:
        raise DataError(f"{len(s)} source vs {len(t)} target points", field="target")
    if len(s) == 0:
        return None
    w = np.ones(len(s)) if weights is None else np.asarray(weights, np.float64)
    w = w / max(w.sum(), 1e-300)
    return s, t, w, w @ s, w @ t


def kabsch(
    source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None
) -> np.ndarray:
    """Least-squares rigid transform `[4, 4]` taking `source` `[C, 3]` to `target`.

    Minimises `sum_c w_c |R s_c + t - t_c|^2` over rotations (det R = +1, the
    reflection case of the SVD is corrected) and translations (Kabsch 1976,
    Umeyama 1991 without scale). Needs at least 3 non-collinear points for a
    unique rotation; with fewer (or collinear ones) some minimiser is returned.
    """
    T = np.eye(4)
    got = _centred(source, target, weights)
    if got is None:
        return T
    s, t, w, cs, ct = got
    H = (s - cs).T @ ((t - ct) * w[:, None])  # [3, 3]
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    T[:3, :3] = R
    T[:3, 3] = ct - R @ cs
    return T


def kabsch_upright(
    source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None
) -> np.ndarray:
    """Least-squares rigid transform `[4, 4]` about the z axis only (yaw and a
    translation): :func:`kabsch` for two frames that share their gravity axis,
    as a ground robot's maps do. The yaw is the angle of the weighted 2-D
    cross-covariance of the horizontal coordinates (closed form)."""
    T = np.eye(4)
    got = _centred(source, target, weights)
    if got is None:
        return T
    s, t, w, cs, ct = got
    a, b = (s - cs)[:, :2] * w[:, None], (t - ct)[:, :2]
    yaw = np.arctan2((a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum(), (a * b).sum())
    c, n = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -n, 0.0], [n, c, 0.0], [0.0, 0.0, 1.0]])
    T[:3, :3] = R
    T[:3, 3] = ct - R @ cs
    return T


def kabsch_batch(
    source: np.ndarray, target: np.ndarray, weights: np.ndarray, upright: bool = False
) -> np.ndarray:
    """:func:`kabsch` (or, `upright`, :func:`kabsch_upright`) of `K` point sets
    at once: `source`, `target` `[K, L, 3]`, `weights` `[K, L]` (0 pads a set
    shorter than `L`; every set needs a positive weight). Returns `[K, 4, 4]`,
    equal to the one-set fits up to float rounding."""
    w = weights / weights.sum(1, keepdims=True)  # [K, L]
    cs = np.einsum("kl,klc->kc", w, source)
    ct = np.einsum("kl,klc->kc", w, target)
    s, t = source - cs[:, None], target - ct[:, None]
    k = len(source)
    R = np.broadcast_to(np.eye(3), (k, 3, 3)).copy()
    if upright:
        a, b = s[..., :2] * w[..., None], t[..., :2]
        yaw = np.arctan2(
            (a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]).sum(1), (a * b).sum((1, 2))
        )
        c, n = np.cos(yaw), np.sin(yaw)
        R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1] = c, -n, n, c
    else:
        H = np.einsum("klc,kld->kcd", s, t * w[..., None])  # [K, 3, 3]
        U, _, Vt = np.linalg.svd(H)
        V, Ut = Vt.transpose(0, 2, 1), U.transpose(0, 2, 1)
        d = np.sign(np.linalg.det(V @ Ut))
        d[d == 0] = 1.0
        D = np.eye(3) * np.stack([np.ones(k), np.ones(k), d], 1)[:, None]
        R = V @ D @ Ut  # D = diag(1, 1, d): no reflection
    T = np.broadcast_to(np.eye(4), (k, 4, 4)).copy()
    T[:, :3, :3] = R
    T[:, :3, 3] = ct - np.einsum("kcd,kd->kc", R, cs)
    return T


def is_rigid(T: np.ndarray, atol: float = 1e-4) -> bool:
    """Whether `T` is a finite rigid 4x4 transform: an orthonormal rotation of
    determinant +1 (within `atol`), a translation, last row 0 0 0 1."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        return False
    R = T[:3, :3]
    return bool(
        np.allclose(R @ R.T, np.eye(3), atol=atol)
        and np.linalg.det(R) > 0
        and np.allclose(T[3], [0, 0, 0, 1])
    )


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points `[P, 3]` moved by the 4x4 transform `T`."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return p @ T[:3, :3].T + T[:3, 3]


@dataclass
class RigidFit:
    """Result of :func:`ransac_rigid`.

    Attributes:
        transformation: `[4, 4]` float64, maps source onto target.
        inliers: `[C]` bool, correspondences within the threshold after the refit.
        num_inliers: `inliers.sum()`.
        rmse: root mean square residual of the inliers (NaN when there are none).
        iterations: minimal samples drawn.
    """

    transformation: np.ndarray
    inliers: np.ndarray
    num_inliers: int
    rmse: float
    iterations: int


def _residuals(T: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.linalg.norm(apply(T, s) - t, axis=1)


def _score(T: np.ndarray, s: np.ndarray, t: np.ndarray, thr: float):
    """(inlier count, MSAC cost) of a hypothesis; larger count then lower cost wins."""
    r = _residuals(T, s, t)
    ok = r < thr
    return int(ok.sum()), float((np.minimum(r, thr) ** 2).sum()), ok


def ransac_rigid(
    source: np.ndarray,
    target: np.ndarray,
    threshold: float = 0.2,
    iterations: int = 1000,
    seed: int = 0,
    refits: int = 3,
    min_spread: float = 1e-3,
) -> RigidFit:
    """Robust rigid fit: RANSAC over minimal 3-point sets + Kabsch refit on inliers.

    Each iteration fits :func:`kabsch` to 3 distinct correspondences (skipping
    near-collinear triples whose triangle area is below `min_spread` m^2) and
    counts the correspondences whose residual is below `threshold`; the
    hypothesis with most inliers (ties: lowest truncated squared residual, MSAC)
    is refitted by least squares on its inliers `refits` times. With fewer than 3
    correspondences, the identity is returned with no inliers.

    Args:
        source: `[C, 3]` points (e.g. matched node centres of graph A).
        target: `[C, 3]` their putative partners (graph B).
        threshold: inlier distance (units of the points, metres for scene graphs).
        iterations: minimal samples drawn (all triples when there are fewer).
        seed: seed of the sampling.
        refits: least-squares refits on the growing inlier set.
        min_spread: smallest triangle area of a minimal sample.

    Returns:
        A :class:`RigidFit`.
    """
    s = np.asarray(source, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(target, dtype=np.float64).reshape(-1, 3)
    if s.shape != t.shape:
        raise DataError(f"{len(s)} source vs {len(t)} target points", field="target")
    c = len(s)
    if c < 3:
        return RigidFit(np.eye(4), np.zeros(c, dtype=bool), 0, float("nan"), 0)
    rng = np.random.default_rng(seed)
    n_all = c * (c - 1) * (c - 2) // 6
    if n_all <= iterations:  # every triple, in a fixed order
        triples = np.array(list(itertools.combinations(range(c), 3)))
    else:
        triples = np.stack([rng.choice(c, 3, replace=False) for _ in range(iterations)])
    best = (-1, np.inf, None, None)
    for tri in triples:
        a, b, d = s[tri]
        if 0.5 * np.linalg.norm(np.cross(b - a, d - a)) < min_spread:
            continue
        T = kabsch(s[tri], t[tri])
        n, cost, ok = _score(T, s, t, threshold)
        if n > best[0] or (n == best[0] and cost < best[1]):
            best = (n, cost, T, ok)
    if best[2] is None:  # every triple degenerate
        return RigidFit(
            np.eye(4), np.zeros(c, dtype=bool), 0, float("nan"), len(triples)
        )
    T, ok = best[2], best[3]
    for _ in range(refits):
        if ok.sum() < 3:
            break
        T_new = kabsch(s[ok], t[ok])
        n, _, ok_new = _score(T_new, s, t, threshold)
        if n < ok.sum():
            break
        T, ok = T_new, ok_new
    r = _residuals(T, s, t)
    rmse = float(np.sqrt((r[ok] ** 2).mean())) if ok.any() else float("nan")
    return RigidFit(T, ok, int(ok.sum()), rmse, len(triples))


def random_rigid(
    rng: np.random.Generator, max_rotation_deg: float, max_m: float
) -> np.ndarray:
    """Random rigid `[4, 4]`: rotation <= max_rotation_deg, translation <= max_m."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.uniform(0.0, max_rotation_deg))
    d = rng.normal(size=3)
    T = np.eye(4)
    from scipy.spatial.transform import Rotation  # scipy.spatial: 0.4 s

    T[:3, :3] = Rotation.from_rotvec(axis * angle).as_matrix()
    T[:3, 3] = d / np.linalg.norm(d) * rng.uniform(0.0, max_m)
    return T


def random_motion(rng: np.random.Generator, max_translation: float = 5.0) -> np.ndarray:
    """A random rigid motion `[4, 4]`: any rotation, translation up to the bound."""
    T = np.eye(4)
    from scipy.spatial.transform import Rotation  # scipy.spatial: 0.4 s

    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    d = rng.normal(size=3)
    T[:3, 3] = d / np.linalg.norm(d) * rng.uniform(0, max_translation)
    return T


def random_yaw_motion(
    rng: np.random.Generator, max_translation: float = 5.0
) -> np.ndarray:
    """A random motion of a mobile robot `[4, 4]`: any yaw about z, a horizontal
    translation up to the bound (maps of one mapper share their gravity axis)."""
    T = np.eye(4)
    from scipy.spatial.transform import Rotation  # scipy.spatial: 0.4 s

    T[:3, :3] = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_matrix()
    a = rng.uniform(-np.pi, np.pi)
    T[:2, 3] = np.array([np.cos(a), np.sin(a)]) * rng.uniform(0, max_translation)
    return T


def _skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices `[K, 3, 3]` of vectors `[K, 3]`."""
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    o = np.zeros_like(x)
    return np.stack(
        [np.stack([o, -z, y], -1), np.stack([z, o, -x], -1), np.stack([-y, x, o], -1)],
        axis=1,
    )


def pose_covariance(
    moved: np.ndarray,
    residuals: np.ndarray,
    noise_floor: float,
    upright: bool = False,
) -> np.ndarray:
    """Covariance `[6, 6]` of a least-squares pose (rotation vector in radians,
    then translation in metres, both in the target frame) from its
    correspondences, by linearisation: ``sigma^2 (J^T J)^-1``.

    Args:
        moved: `[K, 3]` the source points moved by the pose.
        residuals: `[K, 3]` moved minus target.
        noise_floor: the least per-axis noise in metres (a fit of 3 points is
            exact, which says nothing of its error).
        upright: the pose has yaw and translation only: roll and pitch get zero
            variance.
    """
    k = len(moved)
    J = np.concatenate([-_skew(moved), np.broadcast_to(np.eye(3), (k, 3, 3))], 2)
    J = J.reshape(3 * k, 6)  # [3K, 6]
    free = [2, 3, 4, 5] if upright else list(range(6))
    dof = 3 * k - len(free)
    s2 = float((residuals**2).sum()) / max(dof, 1)
    s2 = max(s2, noise_floor**2)
    A = J[:, free].T @ J[:, free]
    cov = np.zeros((6, 6))
    cov[np.ix_(free, free)] = s2 * np.linalg.pinv(A)
    return cov
