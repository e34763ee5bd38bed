"""Point clouds beside scene graphs: reading a user's cloud and refining the
graph's pose with it. P: points, M: nodes.

A cloud is ``.npy`` `[P, 3]` (xyz) or `[P, 4]` (xyz + the node id each point
belongs to, 0 = none), or ``.ply`` / ``.pcd`` read by open3d (xyz only), in the
frame of its graph. Points without a node id are given one: the nearest node
centre within that node's half box diagonal (:func:`assign_to_nodes`).

:func:`refine_pose` then registers the two clouds guided by the matched
instances: ICP from the graph's pose, `one2one_fpfh` with several RANSAC seeds
and `cropped_fpfh` as the fallback (:mod:`sga.geometry.registration`, each
followed by ICP); the candidate with the highest ICP fitness wins (ties: lower
inlier RMSE), so the result is stable and never worse, by fitness, than ICP
from the graph's pose.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sga.data.errors import DataError
from sga.data.safe_files import CLOUD_MAX_BYTES, check_pcd, check_ply, read_npy
from sga.data.scene_graph import SceneGraph
from sga.geometry.instance_geometry import _o3d
from sga.geometry.registration import (
    VOXEL,
    Registration,
    refine_icp,
    register_with_instances,
)
from sga.geometry.verification import half_diagonals

CLOUD_SUFFIXES = (".npy", ".ply", ".pcd")
RANSAC_TRIALS = 3  # one2one_fpfh seeds tried
ICP_ITERATIONS = 50


def read_cloud(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Points `[P, 3]` float64 and node ids `[P]` (str, "" = none) or None.

    Raises:
        DataError: naming the file and what is wrong (suffix, shape, values).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in CLOUD_SUFFIXES:
        raise DataError(
            f"unknown cloud format {suffix!r} (use one of {CLOUD_SUFFIXES})", path=path
        )
    if not path.exists():
        raise DataError("cloud file not found", path=path)
    if suffix == ".npy":
        a = read_npy(path, max_bytes=CLOUD_MAX_BYTES)  # header checked first
        if a.ndim != 2 or a.shape[1] not in (3, 4) or a.dtype.kind not in "iuf":
            raise DataError(
                f"expected a numeric [P, 3] or [P, 4] array, got {a.dtype} {a.shape}",
                path=path,
            )
        ids = None
        if a.shape[1] == 4:
            ids = _node_ids(a[:, 3], path)
        xyz = a[:, :3].astype(np.float64)
        if not np.isfinite(xyz).all():
            raise DataError("non-finite values", path=path)
    else:
        (check_ply if suffix == ".ply" else check_pcd)(path)  # before open3d
        pcd = _o3d().io.read_point_cloud(str(path))
        xyz = np.asarray(pcd.points, dtype=np.float64)
        if not np.isfinite(xyz).all():
            raise DataError("non-finite values", path=path)
        ids = None
    if len(xyz) < 3:
        raise DataError(f"{len(xyz)} points: a cloud needs at least 3", path=path)
    return xyz, ids


def _node_ids(col: np.ndarray, path: Path) -> np.ndarray:
    """Column 4 of a `[P, 4]` cloud as node-id strings ("" for 0): exact
    non-negative integers that fit int64 (as floats: below 2^53, where every
    integer is exact)."""
    if col.dtype.kind == "f":
        if not np.isfinite(col).all() or (col != np.round(col)).any():
            raise DataError("column 4 must hold integer node ids", path=path)
        if col.size and (col.min() < 0 or col.max() >= 2.0**53):
            raise DataError(
                "column 4 must hold node ids in 0..2^53 - 1 (larger ones are not "
                "exact as floats: store the cloud as int64)",
                path=path,
            )
        col = col.astype(np.int64)
    elif col.dtype.kind == "u":
        if col.size and col.max() > np.iinfo(np.int64).max:
            raise DataError("column 4 has node ids beyond int64", path=path)
        col = col.astype(np.int64)
    if col.size and col.min() < 0:
        raise DataError("column 4 must hold non-negative node ids", path=path)
    return np.where(col > 0, col.astype(str), "")


def assign_to_nodes(xyz: np.ndarray, graph: SceneGraph) -> np.ndarray:
    """Node id `[P]` of each point: the nearest node centre within that node's
    half box diagonal ("" where none)."""
    from scipy.spatial import cKDTree

    out = np.full(len(xyz), "", dtype=object)
    if graph.num_nodes == 0 or len(xyz) == 0:
        return out.astype(str)
    pos = graph.pos.double().numpy()
    r = np.maximum(half_diagonals(graph.size.double().numpy()), 1e-3)
    d, j = cKDTree(pos).query(xyz, k=min(8, len(pos)))
    d, j = d.reshape(len(xyz), -1), j.reshape(len(xyz), -1)
    inside = d <= r[j]
    first = np.where(inside.any(1), inside.argmax(1), -1)  # nearest containing
    ids = np.asarray(graph.ids, dtype=object)
    has = first >= 0
    out[has] = ids[j[has, first[has]]]
    return out.astype(str)


@dataclass
class CloudPose:
    """Result of :func:`refine_pose`.

    Attributes:
        transformation: `[4, 4]` B<-A after the cloud registration.
        fitness: inlier fraction of the downsampled cloud A at the ICP threshold.
        inlier_rmse: RMSE of the inliers (metres).
        method: the winning candidate ("icp" from the graph's pose,
            "one2one_fpfh", "cropped_fpfh").
        candidates: every candidate's method, seed, fitness and RMSE.
    """

    transformation: np.ndarray
    fitness: float
    inlier_rmse: float
    method: str
    candidates: list[dict] = field(default_factory=list)


def refine_pose(
    xyz0: np.ndarray,
    ids0: np.ndarray,
    xyz1: np.ndarray,
    ids1: np.ndarray,
    pairs: Sequence[tuple[str, str]],
    init: np.ndarray | None,
    voxel: float = VOXEL,
    trials: int = RANSAC_TRIALS,
) -> CloudPose:
    """Register cloud A onto cloud B guided by matched instance pairs (module doc).

    Args:
        xyz0: `[P0, 3]` cloud A (A's frame); ids0: node id per point `[P0]`.
        xyz1: `[P1, 3]` cloud B (B's frame); ids1: `[P1]`.
        pairs: matched (node id of A, node id of B).
        init: the graph's pose `[4, 4]` B<-A (None: no ICP candidate from it).
        voxel: registration voxel (metres).
        trials: RANSAC seeds of `one2one_fpfh`.
    """
    found: list[tuple[Registration, int]] = []
    if init is not None:
        found.append((refine_icp(xyz0, xyz1, init, voxel, ICP_ITERATIONS), -1))
    for seed in range(trials):
        found.append(
            (
                register_with_instances(
                    xyz0, xyz1, ids0, ids1, pairs, "one2one_fpfh", voxel, seed=seed
                ),
                seed,
            )
        )

    def usable() -> list[tuple[Registration, int]]:
        return [(r, s) for r, s in found if not r.info.get("reason")]

    if max((r.fitness for r, _ in usable()), default=0.0) < 0.3:
        found.append(
            (
                register_with_instances(
                    xyz0, xyz1, ids0, ids1, pairs, "cropped_fpfh", voxel
                ),
                0,
            )
        )
    ok = usable()
    if not ok:
        raise DataError("no matched instance has points in both clouds", field="cloud")
    best, _ = max(ok, key=lambda rs: (rs[0].fitness, -rs[0].inlier_rmse))
    return CloudPose(
        transformation=best.transformation,
        fitness=best.fitness,
        inlier_rmse=best.inlier_rmse,
        method=best.method,
        candidates=[
            {
                "method": r.method,
                "seed": s,
                "fitness": r.fitness,
                "inlier_rmse": r.inlier_rmse,
                "failed": r.info.get("reason"),
            }
            for r, s in found
        ],
    )
