"""Readers for ScanNet scans in the array layout of `shared/data/scannet/scans`. V, K.

A scan folder `scene0000_00/` holds `scene0000_00_vert_all.npy` (float32 [V, 6]:
x, y, z in metres, axis-aligned, r, g, b), `*_ins_label_all.npy` (uint32 [V],
0 = unannotated), `*_sem_label_all.npy` (uint32 [V], NYU40 ids) and optionally
`*_bbox.npy` ([K, 7] axis-aligned cx, cy, cz, dx, dy, dz, NYU40 id) with
`*_bbox_idx.npy` ([K] instance ids).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sga.data.errors import DataError
from sga.data.safe_files import CLOUD_MAX_BYTES, read_npy


@dataclass
class Scan:
    """One ScanNet scan as arrays.

    Attributes:
        scene_id: e.g. "scene0000_00".
        xyz: vertex positions `[V, 3]` float64 (axis-aligned frame, metres).
        rgb: vertex colours `[V, 3]` (0..255) or None.
        instance_ids: `[V]` int64 (0 = unannotated).
        sem_labels: `[V]` int64 NYU40 ids.
        boxes: `[K, 7]` shipped axis-aligned boxes or None.
        box_ids: `[K]` instance ids of `boxes` or None.
    """

    scene_id: str
    xyz: np.ndarray
    rgb: np.ndarray | None
    instance_ids: np.ndarray
    sem_labels: np.ndarray
    boxes: np.ndarray | None = None
    box_ids: np.ndarray | None = None


def load_scan(scan_dir: str | Path) -> Scan:
    """Read a scan folder (see module docstring).

    Raises:
        DataError: a file is missing, or arrays disagree in length or are not finite.
    """
    d = Path(scan_dir)
    sid = d.name

    def _load(suffix: str, required: bool = True) -> np.ndarray | None:
        p = d / f"{sid}_{suffix}.npy"
        if not p.is_file():
            if required:
                raise DataError("file missing", path=str(p))
            return None
        return read_npy(p, max_bytes=CLOUD_MAX_BYTES)

    vert = _load("vert_all")
    if vert.ndim != 2 or vert.shape[1] < 3:
        raise DataError(
            f"shape {list(vert.shape)}, expected [V, 6]",
            path=str(d / f"{sid}_vert_all.npy"),
        )
    ins = _load("ins_label_all").reshape(-1).astype(np.int64)
    sem = _load("sem_label_all").reshape(-1).astype(np.int64)
    if not len(ins) == len(sem) == len(vert):
        raise DataError(
            f"{len(vert)} vertices, {len(ins)} instance ids, "
            f"{len(sem)} semantic labels",
            path=str(d),
        )
    xyz = vert[:, :3].astype(np.float64)
    if not np.isfinite(xyz).all():
        raise DataError(
            "vertex positions contain NaN or Inf", path=str(d / f"{sid}_vert_all.npy")
        )
    boxes, box_ids = _load("bbox", False), _load("bbox_idx", False)
    return Scan(
        scene_id=sid,
        xyz=xyz,
        rgb=vert[:, 3:6].astype(np.float64) if vert.shape[1] >= 6 else None,
        instance_ids=ins,
        sem_labels=sem,
        boxes=None if boxes is None else boxes.astype(np.float64),
        box_ids=None if box_ids is None else box_ids.reshape(-1).astype(np.int64),
    )
