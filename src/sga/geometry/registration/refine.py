"""Refinement of a registration: open3d's point-to-point ICP or small_gicp's
GICP, and open3d's fitness / inlier RMSE of a transform. P: points.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from sga.data.errors import DataError
from sga.geometry.instance_geometry import _o3d, as_points, voxel_downsample
from sga.geometry.registration.features import VOXEL, Registration, _prepare
from sga.geometry.rigid import apply

# the final refinement: open3d point-to-point ICP, or small_gicp's GICP (the
# optional package small-gicp; correspondences up to GICP_DISTANCE_FACTOR x the
# ICP threshold): python bench/bench_registration.py --icp compares them
ICP_BACKENDS = ("open3d", "small_gicp")


GICP_DISTANCE_FACTOR = 2.0


def _icp(src, tgt, init: np.ndarray, threshold: float, iterations: int):
    """Point-to-point ICP; returns the open3d result."""
    reg = _o3d().pipelines.registration
    return reg.registration_icp(
        src,
        tgt,
        threshold,
        init,
        reg.TransformationEstimationPointToPoint(),
        reg.ICPConvergenceCriteria(max_iteration=iterations),
    )


def _check_backend(backend: str) -> None:
    if backend not in ICP_BACKENDS:
        raise ValueError(f"icp_backend {backend!r}, expected one of {ICP_BACKENDS}")


def _gicp(src, tgt, init: np.ndarray, threshold: float, iterations: int) -> np.ndarray:
    """small_gicp's GICP on the downsampled clouds; the source-to-target `[4, 4]`."""
    try:
        import small_gicp
    except ImportError as e:
        raise ImportError(
            "icp_backend='small_gicp' needs the optional package small-gicp "
            f"(pip install small-gicp): {e}"
        ) from e
    res = small_gicp.align(
        np.asarray(tgt.points, dtype=np.float64),
        np.asarray(src.points, dtype=np.float64),
        np.asarray(init, dtype=np.float64),
        registration_type="GICP",
        downsampling_resolution=threshold,
        max_correspondence_distance=GICP_DISTANCE_FACTOR * threshold,
        num_threads=1,
        max_iterations=iterations,
    )
    return np.asarray(res.T_target_source, dtype=np.float64)


def _finish(
    src,
    tgt,
    T: np.ndarray,
    method: str,
    ncorr: int,
    t0: float,
    icp: bool,
    thr: float,
    iterations: int,
    info: dict | None = None,
    backend: str = "open3d",
) -> Registration:
    """Optional ICP (`backend` of :data:`ICP_BACKENDS`), then package a
    Registration; fitness and RMSE are open3d's at `thr` for either backend."""
    reg = _o3d().pipelines.registration
    if icp and backend == "open3d":
        res = _icp(src, tgt, T, thr, iterations)
    elif icp:
        res = reg.evaluate_registration(
            src, tgt, thr, _gicp(src, tgt, T, thr, iterations)
        )
    else:
        res = reg.evaluate_registration(src, tgt, thr, T)
    return Registration(
        transformation=np.asarray(res.transformation, dtype=np.float64).copy(),
        fitness=float(res.fitness),
        inlier_rmse=float(res.inlier_rmse),
        time_s=time.perf_counter() - t0,
        method=method,
        num_correspondences=int(ncorr),
        info=dict(info or {}),
    )


def refine_icp(
    source_xyz: np.ndarray,
    target_xyz: np.ndarray,
    init: np.ndarray,
    voxel: float = VOXEL,
    iterations: int = 50,
    backend: str = "open3d",
) -> Registration:
    """ICP from `init` on the `voxel`-downsampled clouds (threshold `voxel`), as
    the last step of every method here; `backend` of :data:`ICP_BACKENDS`."""
    _check_backend(backend)
    t0 = time.perf_counter()
    src = _prepare(source_xyz, voxel, "source_xyz")
    tgt = _prepare(target_xyz, voxel, "target_xyz")
    return _finish(
        src, tgt, init, "icp", 0, t0, True, voxel, iterations, backend=backend
    )


def _check_T(T: np.ndarray, name: str) -> np.ndarray:
    """A finite rigid 4x4 as float64."""
    M = np.asarray(T, dtype=np.float64)
    if M.shape != (4, 4) or not np.isfinite(M).all():
        raise DataError("expected a finite 4x4 matrix", field=name)
    R = M[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
        raise DataError("rotation part is not a proper rotation", field=name)
    return M


def evaluate_registration(
    source_xyz: np.ndarray,
    target_xyz: np.ndarray,
    transformation: np.ndarray,
    thresholds: Sequence[float] = (0.05, 0.10),
    voxel: float | None = 0.02,
) -> dict[float, dict[str, float]]:
    """Fitness, inlier RMSE and overlap ratio at each distance threshold.

    As in the paper's registration-quality table: `fitness` = fraction of (moved)
    source points with a target point within the threshold, `inlier_rmse` = RMSE
    of those distances, `overlap` = fraction of target points with a source point
    within the threshold.

    Args:
        source_xyz: `[P0, 3]`.
        target_xyz: `[P1, 3]`.
        transformation: source-to-target `[4, 4]`.
        thresholds: distance thresholds (metres).
        voxel: downsample both clouds first (None = use all points).

    Returns:
        threshold -> {"fitness", "inlier_rmse", "overlap"}.
    """
    T = _check_T(transformation, "transformation")
    s, t = as_points(source_xyz, "source_xyz"), as_points(target_xyz, "target_xyz")
    if voxel:
        s, t = voxel_downsample(s, voxel), voxel_downsample(t, voxel)
    s = apply(T, s)
    # distances beyond the largest threshold only need to be known as such (inf):
    # a bounded query prunes most of the tree when the clouds are far apart
    bound = max(map(float, thresholds), default=0.0)
    d_st = _nearest(t, s, bound)
    d_ts = _nearest(s, t, bound)
    out: dict[float, dict[str, float]] = {}
    for thr in thresholds:
        inl = d_st <= thr
        out[float(thr)] = {
            "fitness": float(inl.mean()) if len(s) else 0.0,
            "inlier_rmse": float(np.sqrt((d_st[inl] ** 2).mean()))
            if inl.any()
            else 0.0,
            "overlap": float((d_ts <= thr).mean()) if len(t) else 0.0,
        }
    return out


def _nearest(ref: np.ndarray, query: np.ndarray, bound: float) -> np.ndarray:
    """Distance from each `query` point to its nearest `ref` point, `inf` where
    none lies within `bound`."""
    from scipy.spatial import cKDTree

    if not len(ref):
        return np.full(len(query), np.inf)
    return cKDTree(ref).query(query, k=1, distance_upper_bound=bound)[0]
