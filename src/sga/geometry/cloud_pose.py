"""Point clouds beside scene graphs: refining the graph's pose with them.
P: points, M: nodes.

A cloud is read by :func:`sga.data.io.read_cloud`. Points without a node id
are given one: the nearest node centre within that node's half box diagonal
(:func:`assign_to_nodes`).

:func:`refine_pose` then registers the two clouds guided by the matched
instances: ICP from the graph's pose, `one2one_fpfh` with several RANSAC seeds
and `cropped_fpfh` as the fallback (:mod:`sga.geometry.registration`, each
followed by ICP). Under partial overlap the fitness of the whole cloud can
favour a wrong alignment (a frame's floor and walls fit a map in many places),
so the candidate with the highest *instance support* wins: the share of the
matched instances' points of A that land within `2 * voxel` of a point of
their matched instance in B (a wrong pose cannot put a chair's points on the
matched chair); ties go to fitness, then to the lower inlier RMSE.

Each candidate's agreement with the verified matches is reported too: how many
of the consistent set's node centres (`anchors`) it puts within their
verification tolerance. A winner that keeps fewer than :data:`AGREE_SHARE` of
them *overrules the matches* (`overrules_matches`): the clouds found another
pose than the nodes. It is not refused: on the quarter-room frames without
visual features (`python bench/bench_partial.py --second-scan --clouds --crop
quarter --without-vl`) the nodes' pose was the wrong one where the two
disagreed, and ranking by agreement with a refusal below half of it lost 7 of
60 trials within 5 deg / 0.3 m that this ranking keeps.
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
from sga.geometry.registration.instances import instance_points
from sga.geometry.rigid import apply
from sga.geometry.verification import half_diagonals

RANSAC_TRIALS = 3  # one2one_fpfh seeds tried
ICP_ITERATIONS = 50
AGREE_SHARE = 0.5  # share of the verified matches a pose keeps to agree with them
SUPPORT_VOXELS = 2.0  # instance support radius, in registration voxels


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
        candidates: every candidate's method, seed, fitness, RMSE, agreement
            (anchors within tolerance) and instance support.
        overrules_matches: the winner keeps fewer than :data:`AGREE_SHARE` of
            the verified matches (module docstring); False without anchors.
    """

    transformation: np.ndarray
    fitness: float
    inlier_rmse: float
    method: str
    candidates: list[dict] = field(default_factory=list)
    overrules_matches: bool = False


def _instance_support(
    xyz0: np.ndarray,
    ids0: np.ndarray,
    xyz1: np.ndarray,
    ids1: np.ndarray,
    pairs: Sequence[tuple[str, str]],
    radius: float,
    voxel: float,
):
    """`support(T)`: share of A's matched-instance points that `T` puts within
    `radius` of a point of their matched B instance (module docstring, 2)."""
    from scipy.spatial import cKDTree

    from sga.geometry.instance_geometry import voxel_downsample

    ps = instance_points(xyz0, np.asarray(ids0).astype(str), {a for a, _ in pairs})
    pt = instance_points(xyz1, np.asarray(ids1).astype(str), {b for _, b in pairs})
    parts = [
        (voxel_downsample(ps[a], voxel), cKDTree(pt[b]))
        for a, b in pairs
        if a in ps and b in pt
    ]
    total = sum(len(pa) for pa, _ in parts)

    def support(T: np.ndarray) -> float:
        if not total:
            return 0.0
        hits = sum(
            int(
                np.isfinite(
                    tree.query(apply(T, pa), distance_upper_bound=radius)[0]
                ).sum()
            )
            for pa, tree in parts
        )
        return hits / total

    return support


def _agreement(
    T: np.ndarray, anchors: tuple[np.ndarray, np.ndarray, np.ndarray] | None
) -> int:
    """Anchors `(centres0 [K, 3], centres1 [K, 3], tolerance [K])` that `T` puts
    within tolerance of their partner."""
    if anchors is None or not len(anchors[0]):
        return 0
    c0, c1, tol = anchors
    return int((np.linalg.norm(apply(T, c0) - c1, axis=1) <= tol).sum())


def refine_pose(
    xyz0: np.ndarray,
    ids0: np.ndarray,
    xyz1: np.ndarray,
    ids1: np.ndarray,
    pairs: Sequence[tuple[str, str]],
    init: np.ndarray | None,
    voxel: float = VOXEL,
    trials: int = RANSAC_TRIALS,
    anchors: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> CloudPose:
    """Register cloud A onto cloud B guided by matched instance pairs (module doc).

    Args:
        xyz0: `[P0, 3]` cloud A (A's frame); ids0: node id per point `[P0]`.
        xyz1: `[P1, 3]` cloud B (B's frame); ids1: `[P1]`.
        pairs: matched (node id of A, node id of B).
        init: the graph's pose `[4, 4]` B<-A (None: no ICP candidate from it).
        voxel: registration voxel (metres).
        trials: RANSAC seeds of `one2one_fpfh`.
        anchors: the verified matches as node centres of A `[K, 3]` (A's frame),
            of B `[K, 3]` and their tolerances `[K]` (metres), for the
            candidates' agreement (module docstring); None: not measured.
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
    support = _instance_support(
        np.asarray(xyz0, np.float64), ids0, np.asarray(xyz1, np.float64), ids1,
        pairs, SUPPORT_VOXELS * voxel, voxel,
    )  # fmt: skip
    scored = {
        id(r): (_agreement(r.transformation, anchors), support(r.transformation))
        for r, _ in found
    }
    best, _ = max(
        ok, key=lambda rs: (scored[id(rs[0])][1], rs[0].fitness, -rs[0].inlier_rmse)
    )
    need = 0 if anchors is None else int(np.ceil(AGREE_SHARE * len(anchors[0])))
    candidates = [
        {
            "method": r.method,
            "seed": s,
            "fitness": r.fitness,
            "inlier_rmse": r.inlier_rmse,
            "agreement": scored[id(r)][0],
            "instance_support": scored[id(r)][1],
            "failed": r.info.get("reason"),
        }
        for r, s in found
    ]
    return CloudPose(
        transformation=best.transformation,
        fitness=best.fitness,
        inlier_rmse=best.inlier_rmse,
        method=best.method,
        candidates=candidates,
        overrules_matches=scored[id(best)][0] < need,
    )
