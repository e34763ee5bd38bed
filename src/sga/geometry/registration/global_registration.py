"""Global registration without correspondences: FPFH + RANSAC, RANSAC on
nearest-neighbour points, or KISS-Matcher, then refined (:mod:`.refine`).
P: points, C: correspondences.
"""

from __future__ import annotations

import time

import numpy as np

from sga.geometry.instance_geometry import _o3d, as_points
from sga.geometry.registration.features import (
    RANSAC_MAX_ITERATION,
    VOXEL,
    Registration,
    _fpfh_correspondences,
    _nn_correspondences,
    _prepare,
    _ransac_on_correspondences,
)
from sga.geometry.registration.refine import (
    _check_backend,
    _check_T,
    _finish,
)

METHODS = ("points", "fpfh", "kiss")  # global: no correspondences


KISS_VOXEL_FACTOR = 2.0  # KISS-Matcher's voxel, relative to the registration voxel


def register(
    source_xyz: np.ndarray,
    target_xyz: np.ndarray,
    method: str = "fpfh",
    voxel: float = VOXEL,
    *,
    seed: int = 0,
    max_iteration: int = RANSAC_MAX_ITERATION,
    confidence: float = 0.999,
    icp: bool = True,
    icp_threshold: float | None = None,
    icp_iterations: int = 50,
    init: np.ndarray | None = None,
    max_keypoints: int | None = 5000,
    icp_backend: str = "open3d",
) -> Registration:
    """Global registration of two point clouds, refined by ICP.

    Args:
        source_xyz: source points `[P0, 3]`.
        target_xyz: target points `[P1, 3]`.
        method: `"fpfh"` (FPFH mutual-nearest features + RANSAC), `"kiss"`
            (KISS-Matcher, the optional package kiss-matcher: faster-PFH
            features, graduated non-convexity; voxel `KISS_VOXEL_FACTOR` x
            `voxel`) or `"points"`
            (RANSAC on nearest-neighbour point pairs at the initial pose, no
            features).
        voxel: downsampling voxel (metres); FPFH radius 5x, RANSAC distance 1.5x.
        seed: open3d random seed (RANSAC is deterministic for a seed up to the
            order of its parallel iterations).
        max_iteration: RANSAC iterations.
        confidence: RANSAC early-stop confidence.
        icp: refine with ICP.
        icp_threshold: ICP correspondence distance (default `voxel`).
        icp_iterations: ICP iterations.
        init: initial source-to-target transform `[4, 4]` applied before `"points"`.
        max_keypoints: source points (seeded random subset) that seek a
            correspondence; None = all (exact 33-d nearest neighbours are slow).
        icp_backend: `"open3d"` (point-to-point ICP) or `"small_gicp"` (GICP of
            the optional package small-gicp, one thread), see
            :data:`ICP_BACKENDS`.

    Returns:
        A :class:`Registration` (fitness/RMSE of the final ICP, or of the RANSAC
        result without ICP, at `icp_threshold`).
    """
    if method not in METHODS:
        raise ValueError(f"method {method!r}, expected one of {METHODS}")
    _check_backend(icp_backend)
    t0 = time.perf_counter()
    o3d = _o3d()
    o3d.utility.random.seed(int(seed))
    src, tgt = (
        _prepare(source_xyz, voxel, "source_xyz"),
        _prepare(target_xyz, voxel, "target_xyz"),
    )
    T0 = np.eye(4) if init is None else _check_T(init, "init")
    if method == "fpfh":
        corr = _fpfh_correspondences(src, tgt, voxel, max_keypoints, seed)
        T = _ransac_on_correspondences(src, tgt, corr, voxel, max_iteration, confidence)
    elif method == "kiss":
        T, n = _kiss(source_xyz, target_xyz, KISS_VOXEL_FACTOR * voxel)
        corr = np.zeros((n, 2), dtype=np.int64)  # counted only
    else:
        moved = o3d.geometry.PointCloud(src).transform(T0)
        corr = _nn_correspondences(moved, tgt)
        if max_keypoints is not None and len(corr) > max_keypoints:
            rng = np.random.default_rng(seed)
            corr = corr[np.sort(rng.choice(len(corr), max_keypoints, replace=False))]
        T = _ransac_on_correspondences(src, tgt, corr, voxel, max_iteration, confidence)
        if len(corr) < 3:
            T = T0
    return _finish(
        src,
        tgt,
        T,
        method,
        len(corr),
        t0,
        icp,
        icp_threshold or voxel,
        icp_iterations,
        backend=icp_backend,
    )


def _kiss(source_xyz: np.ndarray, target_xyz: np.ndarray, voxel: float):
    """KISS-Matcher's global estimate `[4, 4]` and its final correspondence count
    (identity and 0 when it finds no valid solution)."""
    try:
        import kiss_matcher
    except ImportError as e:
        raise ImportError(
            "method='kiss' needs the optional package kiss-matcher "
            f"(pip install kiss-matcher): {e}"
        ) from None
    matcher = kiss_matcher.KISSMatcher(kiss_matcher.KISSMatcherConfig(voxel_size=voxel))
    sol = matcher.estimate(
        as_points(source_xyz, "source_xyz").astype(np.float32),
        as_points(target_xyz, "target_xyz").astype(np.float32),
    )
    T = np.eye(4)
    if sol.valid:
        T[:3, :3] = np.asarray(sol.rotation, dtype=np.float64)
        T[:3, 3] = np.asarray(sol.translation, dtype=np.float64).reshape(3)
    return T, len(matcher.get_final_correspondences()) if sol.valid else 0
