"""Point-cloud primitives (open3d). P: points, K: instances, V: voxels.

Instance cleaning (DBSCAN largest cluster, statistical outlier removal, voxel
downsampling), PCA oriented bounding boxes and voxel-level 3D IoU, as used by
OpenSGA's scene graph building (Section 5.1, step 4, and Appendix A).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sga.data.errors import DataError
from sga.data.scene_graph import matrix_to_quat

#: Fewest points a PCA box is fitted to.
MIN_BOX_POINTS = 4

CLEAN_VOXEL = 0.02  # metres: voxel of a cleaned instance cloud
IOU_VOXEL = 0.05  # metres: voxel of the 3D IoU of two instances


def _o3d():
    """Import open3d lazily (it is slow to import and prints nothing we need)."""
    import open3d as o3d

    return o3d


def as_points(xyz: np.ndarray, name: str = "xyz") -> np.ndarray:
    """Check a point array `[P, 3]` is finite and return it as float64."""
    a = np.asarray(xyz)
    if a.ndim != 2 or a.shape[1] < 3:
        raise DataError(f"shape {list(a.shape)}, expected [P, 3]", field=name)
    a = np.ascontiguousarray(a[:, :3], dtype=np.float64)
    if not np.isfinite(a).all():
        raise DataError("contains NaN or Inf", field=name)
    return a


def to_o3d(xyz: np.ndarray):
    """Points `[P, 3]` -> `open3d.geometry.PointCloud`."""
    o3d = _o3d()
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(as_points(xyz)))


def voxel_downsample(xyz: np.ndarray, voxel: float) -> np.ndarray:
    """Voxel-grid filter (centroid per occupied voxel) `[P, 3]` -> `[P', 3]`."""
    pts = as_points(xyz)
    if voxel <= 0 or len(pts) == 0:
        return pts
    return np.asarray(to_o3d(pts).voxel_down_sample(voxel).points)


def largest_cluster(
    xyz: np.ndarray, eps: float = 0.1, min_points: int = 3
) -> np.ndarray:
    """Points of the largest DBSCAN cluster (noise dropped); all points if none."""
    pts = as_points(xyz)
    if len(pts) < max(min_points, 2):
        return pts
    labels = np.asarray(to_o3d(pts).cluster_dbscan(eps, min_points))
    valid = labels[labels >= 0]
    if valid.size == 0:
        return pts
    best = np.bincount(valid).argmax()
    return pts[labels == best]


def remove_statistical_outliers(
    xyz: np.ndarray, nb_neighbors: int = 20, std_ratio: float = 2.0
) -> np.ndarray:
    """Statistical outlier removal: drop points far from their neighbours."""
    pts = as_points(xyz)
    if len(pts) <= nb_neighbors:
        return pts
    _, keep = to_o3d(pts).remove_statistical_outlier(nb_neighbors, std_ratio)
    return pts[np.asarray(keep, dtype=np.int64)]


def clean_instance(
    xyz: np.ndarray,
    voxel: float = CLEAN_VOXEL,
    dbscan_eps: float = 0.1,
    dbscan_min_points: int = 3,
    sor_neighbors: int = 20,
    sor_std: float = 2.0,
) -> np.ndarray:
    """DBSCAN largest cluster -> statistical outlier removal -> voxel downsampling."""
    pts = largest_cluster(xyz, dbscan_eps, dbscan_min_points)
    pts = remove_statistical_outliers(pts, sor_neighbors, sor_std)
    return voxel_downsample(pts, voxel)


@dataclass(frozen=True)
class OrientedBox:
    """A PCA oriented bounding box.

    Attributes:
        centre: box centre `[3]` (the middle of the extent, not the mean).
        size: extents `[3]` along the box axes, largest variance first.
        rotation: `[3, 3]`, columns are the box axes (a proper rotation, det +1).
    """

    centre: np.ndarray
    size: np.ndarray
    rotation: np.ndarray

    @property
    def quat(self) -> np.ndarray:
        """Orientation as a unit quaternion `[4]` (x, y, z, w)."""
        return matrix_to_quat(self.rotation)


def pca_obb(
    xyz: np.ndarray, min_extent: float = 0.0, rank_tol: float = 1e-6
) -> OrientedBox:
    """PCA oriented bounding box of `[P, 3]` points.

    The axes are the eigenvectors of the point covariance, ordered by decreasing
    variance and made right-handed; the size is the extent of the points along them.
    A planar instance gives a thin box whose thickness is floored at `min_extent`.

    Raises:
        DataError: fewer than :data:`MIN_BOX_POINTS` points, or the points are
            (numerically) collinear or coincident, so no box orientation exists.
    """
    pts = as_points(xyz)
    if len(pts) < MIN_BOX_POINTS:
        raise DataError(f"{len(pts)} points, a box needs {MIN_BOX_POINTS}", field="xyz")
    mean = pts.mean(0)
    x = pts - mean
    cov = x.T @ x / len(pts)
    evals, evecs = np.linalg.eigh(cov)  # ascending
    order = np.argsort(evals)[::-1]
    evals, R = evals[order], evecs[:, order]
    scale = max(float(evals[0]), 1e-30)
    if evals[0] <= 1e-18 or evals[1] / scale < rank_tol:
        raise DataError(
            "points are collinear or coincident: no box orientation", field="xyz"
        )
    # canonical signs: each axis' largest component positive, then right-handed
    for k in range(2):
        if R[np.abs(R[:, k]).argmax(), k] < 0:
            R[:, k] = -R[:, k]
    R[:, 2] = np.cross(R[:, 0], R[:, 1])
    local = x @ R  # [P, 3]
    lo, hi = local.min(0), local.max(0)
    size = np.maximum(hi - lo, min_extent)
    centre = mean + R @ ((lo + hi) / 2)
    return OrientedBox(centre=centre, size=size, rotation=R)


def voxel_keys(xyz: np.ndarray, voxel: float) -> np.ndarray:
    """Unique integer voxel coordinates `[V, 3]` occupied by the points."""
    pts = as_points(xyz)
    if len(pts) == 0:
        return np.zeros((0, 3), dtype=np.int64)
    return np.unique(np.floor(pts / voxel).astype(np.int64), axis=0)


def _as_void(keys: np.ndarray) -> np.ndarray:
    """View integer rows `[V, 3]` as one comparable scalar per row."""
    k = np.ascontiguousarray(keys, dtype=np.int64)
    return k.view(np.dtype((np.void, k.dtype.itemsize * 3))).ravel()


def voxel_iou(xyz_a: np.ndarray, xyz_b: np.ndarray, voxel: float = IOU_VOXEL) -> float:
    """Voxel-level 3D IoU of two point sets (occupied voxels of side `voxel`)."""
    ka, kb = _as_void(voxel_keys(xyz_a, voxel)), _as_void(voxel_keys(xyz_b, voxel))
    if len(ka) == 0 and len(kb) == 0:
        return 0.0
    inter = np.intersect1d(ka, kb, assume_unique=True).size
    return inter / (len(ka) + len(kb) - inter)
