"""Frame scene graphs from posed images by projecting a labelled scan. V, N, H, W.

ScanNet gives colour intrinsics and camera-to-world poses in the scan's *unaligned*
frame; the vertices we project are axis-aligned, so the camera-to-aligned-world pose
is `axis_align_matrix @ pose`. Visibility comes from a z-buffer over the projected
vertices (on a coarse pixel grid, since mesh vertices are sparse); the frame graph
holds the visible instances with their visible points, in the camera frame, and its
ground-truth matches to the scan graph follow from the instance ids.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sga.data.errors import DataError
from sga.data.safe_pickle import load_plain_pickle
from sga.data.scene_graph import KNN_K, KNN_MAX_DIST, SceneGraph
from sga.geometry.graph_from_points import (
    graph_from_instances,
    instance_clouds,
    max_extent,
)
from sga.geometry.instance_geometry import CLEAN_VOXEL, as_points
from sga.geometry.rigid import apply

#: ScanNet colour image size (width, height).
SCANNET_IMAGE_SIZE = (1296, 968)


@dataclass
class CameraFrame:
    """A posed colour frame.

    Attributes:
        frame_id: e.g. "00011" (image file stem).
        scene_id: e.g. "scene0000_00".
        intrinsics: `[3, 3]` pinhole matrix (pixels).
        cam_to_world: `[4, 4]` camera-to-world pose in the axis-aligned scan frame
            (camera looks along +z, x right, y down).
        image_size: (width, height) in pixels.
    """

    frame_id: str
    scene_id: str
    intrinsics: np.ndarray
    cam_to_world: np.ndarray
    image_size: tuple[int, int] = SCANNET_IMAGE_SIZE

    def __post_init__(self) -> None:
        K = np.asarray(self.intrinsics, dtype=np.float64)
        K = K[:3, :3] if K.shape == (4, 4) else K
        T = np.asarray(self.cam_to_world, dtype=np.float64)
        where = f"{self.scene_id}/{self.frame_id}"
        if (
            K.shape != (3, 3)
            or not np.isfinite(K).all()
            or K[0, 0] <= 0
            or K[1, 1] <= 0
        ):
            raise DataError(
                "intrinsics must be a finite 3x3 with positive focal",
                sample=where,
                field="intrinsics",
            )
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise DataError("pose must be a finite 4x4", sample=where, field="pose")
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-3) or np.linalg.det(R) <= 0:
            raise DataError(
                "pose rotation is not a proper rotation", sample=where, field="pose"
            )
        self.intrinsics, self.cam_to_world = K, T


def load_posed_frames(
    infos_path: str | Path, scene_id: str | None = None
) -> tuple[list[CameraFrame], list[dict]]:
    """Read posed frames from an mmdetection3d-style `scannet_infos.pkl` (safely).

    Args:
        infos_path: the pickle (a list of per-scene dicts with `intrinsics`,
            `extrinsics` (camera-to-world, unaligned), `img_paths` and
            `annos.axis_align_matrix`).
        scene_id: only this scene (`point_cloud.lidar_idx`); None = all.

    Returns:
        (frames whose pose is valid, skipped frames as dicts with `scene_id`,
        `frame_id` and `reason`). Non-finite or non-rigid poses are skipped.
    """
    data = load_plain_pickle(infos_path)
    if not isinstance(data, list):
        raise DataError("expected a list of scene infos", path=str(infos_path))
    frames, skipped = [], []
    for k, info in enumerate(data):
        try:
            sid = str(info["point_cloud"]["lidar_idx"])
            if scene_id is not None and sid != scene_id:
                continue
            K = np.asarray(info["intrinsics"], dtype=np.float64)
            A = np.asarray(info["annos"]["axis_align_matrix"], dtype=np.float64)
            poses, paths = info["extrinsics"], info["img_paths"]
        except (KeyError, TypeError) as e:
            raise DataError(
                f"missing field {e}", path=str(infos_path), sample=k
            ) from None
        for pose, p in zip(poses, paths, strict=True):
            fid = Path(str(p)).stem
            try:
                P = np.asarray(pose, dtype=np.float64)
                P = A @ P if np.isfinite(P).all() and P.shape == (4, 4) else P
                frames.append(CameraFrame(fid, sid, K, P))
            except DataError as e:
                skipped.append({"scene_id": sid, "frame_id": fid, "reason": str(e)})
    return frames, skipped


def project(xyz: np.ndarray, frame: CameraFrame) -> tuple[np.ndarray, np.ndarray]:
    """World points `[V, 3]` -> (camera-frame points `[V, 3]`, pixels `[V, 2]`)."""
    pts = as_points(xyz)
    w2c = np.linalg.inv(frame.cam_to_world)
    cam = apply(w2c, pts)
    z = np.where(np.abs(cam[:, 2]) < 1e-9, 1e-9, cam[:, 2])
    uv = (cam[:, :2] / z[:, None]) * frame.intrinsics[
        [0, 1], [0, 1]
    ] + frame.intrinsics[:2, 2]
    return cam, uv


def visible_mask(
    xyz: np.ndarray,
    frame: CameraFrame,
    *,
    cell: int = 16,
    depth_tol: float = 0.1,
    near: float = 0.1,
    far: float = 10.0,
) -> np.ndarray:
    """Which points the camera sees: in the image, in depth range, not occluded.

    A z-buffer keeps the nearest depth per `cell` x `cell` pixel block; a point is
    visible if it is within `depth_tol` (+ 2 % of its depth) of that depth.

    Returns:
        `[V]` bool.
    """
    cam, uv = project(xyz, frame)
    w, h = frame.image_size
    z = cam[:, 2]
    ok = (
        (z > near)
        & (z < far)
        & (uv[:, 0] >= 0)
        & (uv[:, 0] < w)
        & (uv[:, 1] >= 0)
        & (uv[:, 1] < h)
    )
    if not ok.any():
        return ok
    gw = (w + cell - 1) // cell
    cx = (uv[ok, 0] // cell).astype(np.int64)
    cy = (uv[ok, 1] // cell).astype(np.int64)
    flat = cy * gw + cx
    zbuf = np.full(gw * ((h + cell - 1) // cell), np.inf)
    np.minimum.at(zbuf, flat, z[ok])
    vis = np.zeros(len(z), dtype=bool)
    vis[np.flatnonzero(ok)] = z[ok] <= zbuf[flat] + depth_tol + 0.02 * z[ok]
    return vis


def frame_graph(
    xyz: np.ndarray,
    instance_ids: np.ndarray,
    names: Mapping[int, str],
    frame: CameraFrame,
    scan_graph: SceneGraph | None = None,
    *,
    min_points: int = 10,
    voxel: float = CLEAN_VOXEL,
    text: bool = True,
    k: int = KNN_K,
    max_dist: float | None = KNN_MAX_DIST,
    cell: int = 16,
    depth_tol: float = 0.1,
) -> tuple[SceneGraph, np.ndarray | None, dict[int, np.ndarray]]:
    """Scene graph of what one posed frame sees of a labelled scan.

    Args:
        xyz: scan points `[V, 3]` (axis-aligned frame).
        instance_ids: `[V]` (0 = unannotated).
        names: instance id -> label.
        frame: the posed camera.
        scan_graph: the scan's graph; when given, ground-truth matches are returned.
        min_points: instances with fewer visible (cleaned) points are left out.
        voxel: instance voxel size (metres).
        text: embed names with SBERT.
        k: kNN edges per node.
        max_dist: longest edge (metres).
        cell: z-buffer pixel block size.
        depth_tol: z-buffer depth tolerance (metres).

    Returns:
        (frame graph in the camera frame, node ids = instance ids, `meta` with
        `frame_id`, `scene_id`, `num_visible_points`; matches0 `[N]` int64 index
        into `scan_graph` (-1 = not in it) or None; visible instance points
        `{id: [P, 3]}` in the camera frame). A frame that sees no instance gives
        an empty graph (`meta["empty"] = True`).
    """
    pts = as_points(xyz)
    ins = np.asarray(instance_ids).reshape(-1).astype(np.int64)
    vis = visible_mask(pts, frame, cell=cell, depth_tol=depth_tol)
    cam, _ = project(pts[vis], frame)
    clouds, skipped = instance_clouds(cam, ins[vis], voxel=voxel, min_points=min_points)
    meta = {
        "frame_id": frame.frame_id,
        "scene_id": frame.scene_id,
        "num_visible_points": int(vis.sum()),
        "empty": not clouds,
    }
    g = graph_from_instances(
        clouds,
        names,
        extent=max_extent(cam),
        text=text,
        k=k,
        max_dist=max_dist,
        skipped=skipped,
        meta=meta,
        min_extent=voxel,
    )
    matches = None
    if scan_graph is not None:
        idx = {nid: j for j, nid in enumerate(scan_graph.ids)}
        matches = np.array([idx.get(i, -1) for i in g.ids], dtype=np.int64)
    return g, matches, {int(i): clouds[int(i)] for i in g.ids}
