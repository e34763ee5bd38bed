"""Multiview fusion of per-frame instances into a map (OpenSGA Appendix A). P, D.

Two observations are the same object when their SBERT text cosine similarity and
their voxel-level 3D IoU both exceed thresholds. The rule is applied sequentially
over the frames (each observation merges into the best-overlapping map instance or
starts a new one), then all map instances are compared again and merged until
nothing changes (post-merging, which removes duplicates left by revisits). A centre
distance check runs first to skip unlikely pairs. Merging averages the features
(weighted by the number of merged observations), aggregates the points and
downsamples them with a voxel grid; boxes are recomputed from the merged points by
:func:`fused_graph`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from sga.data.scene_graph import KNN_K, KNN_MAX_DIST, SceneGraph
from sga.geometry.graph_from_points import graph_from_instances
from sga.geometry.instance_geometry import (
    CLEAN_VOXEL,
    IOU_VOXEL,
    as_points,
    voxel_downsample,
    voxel_iou,
)


@dataclass
class Instance:
    """One observed (or fused) object instance.

    Attributes:
        points: `[P, 3]` points in the map frame.
        name: label text.
        text: SBERT feature `[Dt]` or None (then names must be equal to merge).
        vl: vision-language feature `[Dv]` or None.
        count: observations merged into this instance.
        sources: (frame, index) of the merged observations.
    """

    points: np.ndarray
    name: str
    text: np.ndarray | None = None
    vl: np.ndarray | None = None
    count: int = 1
    sources: list[tuple[int, int]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.points = as_points(self.points, "points")

    @property
    def centre(self) -> np.ndarray:
        """Centre of the axis-aligned extent `[3]`."""
        return (self.points.min(0) + self.points.max(0)) / 2


def _text_sim(a: Instance, b: Instance) -> float:
    """Cosine similarity of text features (1/0 by name equality without them)."""
    if a.text is None or b.text is None:
        return float(a.name == b.name)
    na, nb = np.linalg.norm(a.text), np.linalg.norm(b.text)
    return float(a.text @ b.text / max(na * nb, 1e-12))


def _mean(x: np.ndarray | None, y: np.ndarray | None, wx: int, wy: int):
    """Count-weighted mean of two optional features."""
    if x is None or y is None:
        return x if y is None else y
    return (np.asarray(x, np.float64) * wx + np.asarray(y, np.float64) * wy) / (wx + wy)


def merge(a: Instance, b: Instance, voxel: float = CLEAN_VOXEL) -> Instance:
    """Merge two instances: weighted-mean features, union of points, voxel grid."""
    name = a.name if a.count >= b.count else b.name
    return Instance(
        points=voxel_downsample(np.r_[a.points, b.points], voxel),
        name=name,
        text=_mean(a.text, b.text, a.count, b.count),
        vl=_mean(a.vl, b.vl, a.count, b.count),
        count=a.count + b.count,
        sources=a.sources + b.sources,
    )


@dataclass(frozen=True)
class FusionConfig:
    """Thresholds of the fusion.

    Attributes:
        iou_thr: least voxel 3D IoU of the same object.
        text_thr: least text cosine similarity of the same object.
        iou_voxel: voxel side of the IoU (metres).
        voxel: voxel grid of the merged points (metres).
        centre_dist: pairs whose centres are farther apart are never compared.
        max_rounds: post-merging rounds at most.
    """

    iou_thr: float = 0.25
    text_thr: float = 0.8
    iou_voxel: float = IOU_VOXEL
    voxel: float = CLEAN_VOXEL
    centre_dist: float = 1.5
    max_rounds: int = 20


def _same(a: Instance, b: Instance, cfg: FusionConfig) -> float:
    """IoU if a and b pass the centre, text and IoU checks, else -1."""
    if np.linalg.norm(a.centre - b.centre) > cfg.centre_dist:
        return -1.0
    if _text_sim(a, b) < cfg.text_thr:
        return -1.0
    iou = voxel_iou(a.points, b.points, cfg.iou_voxel)
    return iou if iou >= cfg.iou_thr else -1.0


def fuse_instances(
    frames: Sequence[Sequence[Instance]], config: FusionConfig | None = None
) -> tuple[list[Instance], dict[str, int]]:
    """Fuse per-frame observations into map instances.

    Args:
        frames: per frame, its observed instances (points already in the map frame).
        config: thresholds (default :class:`FusionConfig`).

    Returns:
        (fused instances, stats: `observations`, `sequential` (instances after the
        sequential pass), `post_merged` (merges by post-merging), `rounds`,
        `skipped_empty` (observations without points)).
    """
    cfg = config or FusionConfig()
    out: list[Instance] = []
    stats = {"observations": 0, "skipped_empty": 0}
    for f, obs in enumerate(frames):
        for j, ob in enumerate(obs):
            stats["observations"] += 1
            if len(ob.points) == 0:
                stats["skipped_empty"] += 1
                continue
            ob = Instance(
                ob.points, ob.name, ob.text, ob.vl, ob.count, ob.sources or [(f, j)]
            )
            scores = [_same(m, ob, cfg) for m in out]
            best = int(np.argmax(scores)) if scores else -1
            if best >= 0 and scores[best] >= 0:
                out[best] = merge(out[best], ob, cfg.voxel)
            else:
                out.append(
                    Instance(
                        voxel_downsample(ob.points, cfg.voxel),
                        ob.name,
                        ob.text,
                        ob.vl,
                        ob.count,
                        ob.sources,
                    )
                )
    stats["sequential"] = len(out)
    merged, rounds = 0, 0
    while rounds < cfg.max_rounds:
        rounds += 1
        best = (-1.0, -1, -1)
        for a in range(len(out)):
            for b in range(a + 1, len(out)):
                s = _same(out[a], out[b], cfg)
                if s > best[0]:
                    best = (s, a, b)
        if best[0] < 0:
            break
        _, a, b = best
        out[a] = merge(out[a], out[b], cfg.voxel)
        del out[b]
        merged += 1
    stats.update(post_merged=merged, rounds=rounds)
    return out, stats


def fused_graph(
    instances: Sequence[Instance],
    *,
    k: int = KNN_K,
    max_dist: float | None = KNN_MAX_DIST,
    extent: float | None = None,
    meta: dict | None = None,
) -> SceneGraph:
    """Scene graph of fused instances: boxes recomputed, averaged features kept.

    Node ids are "0".."N-1" in instance order (degenerate instances are skipped
    and counted in `meta["skipped"]`); `text`/`vl` are the averaged features when
    every instance has them (otherwise SBERT of the names / None).
    """
    clouds = {i: ins.points for i, ins in enumerate(instances)}
    names = {i: ins.name for i, ins in enumerate(instances)}
    has_vl = bool(instances) and all(i.vl is not None for i in instances)
    vl = {i: ins.vl for i, ins in enumerate(instances)} if has_vl else None
    has_text = bool(instances) and all(i.text is not None for i in instances)
    g = graph_from_instances(
        clouds,
        names,
        vl,
        extent=extent,
        text=not has_text,
        k=k,
        max_dist=max_dist,
        meta=meta,
    )
    if has_text:
        import torch

        g.text = torch.tensor(
            np.stack([instances[int(i)].text for i in g.ids]), dtype=torch.float32
        )
    return g
