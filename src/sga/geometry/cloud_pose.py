"""Point clouds beside scene graphs: refining the graph's pose with them.
P: points, M: nodes.

A cloud is read by :func:`sga.data.io.read_cloud`. Points without a node id
are given one: the nearest node centre within that node's half box diagonal
(:func:`assign_to_nodes`).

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

import numpy as np

from sga.data.errors import DataError
from sga.data.scene_graph import SceneGraph
from sga.geometry.registration import (
    VOXEL,
    Registration,
    refine_icp,
    register_with_instances,
)
from sga.geometry.verification import half_diagonals

RANSAC_TRIALS = 3  # one2one_fpfh seeds tried
ICP_ITERATIONS = 50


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
