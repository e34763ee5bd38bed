"""The building blocks of global registration (open3d): voxel-downsampled clouds,
FPFH features, their mutual matches and RANSAC on correspondences; and the result
of any registration. P: points, C: correspondences.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sga.data.errors import DataError
from sga.geometry.instance_geometry import _o3d, as_points, to_o3d

VOXEL = 0.05  # metres: registration voxel


RANSAC_MAX_ITERATION = 100_000


@dataclass
class Registration:
    """Result of a registration.

    Attributes:
        transformation: `[4, 4]` float64, maps source onto target.
        fitness: inlier fraction of the (downsampled) source at the ICP threshold.
        inlier_rmse: RMSE of the inlier correspondences (metres).
        time_s: wall time of the whole call (seconds).
        method: method name.
        num_correspondences: putative correspondences handed to RANSAC.
        info: extra plain details (e.g. cropped point counts).
    """

    transformation: np.ndarray
    fitness: float
    inlier_rmse: float
    time_s: float
    method: str = "fpfh"
    num_correspondences: int = 0
    info: dict = field(default_factory=dict)


def _prepare(xyz: np.ndarray, voxel: float, name: str):
    """Downsample and estimate normals; returns an open3d cloud."""
    o3d = _o3d()
    pts = as_points(xyz, name)
    if len(pts) < 3:
        raise DataError(f"{len(pts)} points, registration needs at least 3", field=name)
    pcd = to_o3d(pts).voxel_down_sample(voxel)
    pcd.estimate_normals(
        o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30)
    )
    return pcd


def _fpfh(pcd, voxel: float):
    """FPFH features (33-d) of a cloud with normals."""
    o3d = _o3d()
    return o3d.pipelines.registration.compute_fpfh_feature(
        pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)
    )


def _fpfh_correspondences(
    src, tgt, voxel: float, max_keypoints: int | None, seed: int
) -> np.ndarray:
    """Mutual FPFH matches `[C, 2]` between two prepared clouds (indices into
    src, tgt)."""
    f0 = np.asarray(_fpfh(src, voxel).data).T
    f1 = np.asarray(_fpfh(tgt, voxel).data).T
    return _mutual_feature_matches(f0, f1, max_keypoints, seed)


def _mutual_feature_matches(
    f0: np.ndarray, f1: np.ndarray, max_keypoints: int | None = None, seed: int = 0
) -> np.ndarray:
    """Mutual nearest neighbours in feature space `[C, 2]` (rows of f0, rows of f1).

    With `max_keypoints`, only a seeded random subset of the rows of `f0` is
    queried (the mutual check still runs against all of `f0`), which bounds the
    cost of exact nearest neighbours in 33-d FPFH space.
    """
    from scipy.spatial import cKDTree

    if len(f0) == 0 or len(f1) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    i = np.arange(len(f0))
    if max_keypoints is not None and len(f0) > max_keypoints:
        rng = np.random.default_rng(seed)
        i = np.sort(rng.choice(len(f0), size=max_keypoints, replace=False))
    _, n01 = cKDTree(f1).query(f0[i], k=1)
    uniq, inv = np.unique(n01, return_inverse=True)
    _, n10 = cKDTree(f0).query(f1[uniq], k=1)
    keep = n10[inv] == i
    return np.stack([i[keep], n01[keep]], axis=1).astype(np.int64)


def _ransac_on_correspondences(
    src, tgt, corr: np.ndarray, voxel: float, max_iteration: int, confidence: float
):
    """RANSAC rigid fit on given correspondences `[C, 2]`; returns a 4x4."""
    o3d = _o3d()
    reg = o3d.pipelines.registration
    if len(corr) < 3:
        return np.eye(4)
    dist = 1.5 * voxel
    res = reg.registration_ransac_based_on_correspondence(
        src,
        tgt,
        o3d.utility.Vector2iVector(corr.astype(np.int32)),
        dist,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [
            reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
            reg.CorrespondenceCheckerBasedOnDistance(dist),
        ],
        reg.RANSACConvergenceCriteria(max_iteration, confidence),
    )
    return np.asarray(res.transformation)


def _nn_correspondences(src, tgt) -> np.ndarray:
    """Each source point paired with its nearest target point at the identity."""
    from scipy.spatial import cKDTree

    s, t = np.asarray(src.points), np.asarray(tgt.points)
    _, j = cKDTree(t).query(s, k=1)
    return np.stack([np.arange(len(s)), j], axis=1).astype(np.int64)
