"""Fusion of box-only scene graphs in one frame into a local submap. N: nodes.

The rule of the project's multiview fusion (:mod:`sga.geometry.fusion`, OpenSGA
Appendix A) applied to nodes that carry boxes instead of points: two nodes are
one object when their centres are within ``centre_dist``, their text cosine
(equal names without text features) is at least ``text_thr`` and the 3D IoU of
their boxes is at least ``iou_thr`` (the thresholds of
:class:`~sga.geometry.fusion.FusionConfig`). An oriented box is taken as the
axis-aligned box that holds it. The graphs are folded in order: each node
merges into the best-overlapping node of the submap (one per graph) or is added.
A merged node's box is the union of the boxes (a partly seen object grows as
more of it is seen) and its centre that box's; its features are the
count-weighted means.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from sga.data.scene_graph import UPRIGHT, SceneGraph, quat_to_matrix
from sga.geometry.fusion import FusionConfig


@dataclass(frozen=True)
class Boxes:
    """A graph's nodes as fusion reads them, in the graph's own frame: read once
    from a :class:`SceneGraph` (:meth:`of`), moved by any pose at little cost
    (a window's frames are fused again in every new frame).

    Attributes:
        ids, names: per node.
        pos: `[N, 3]` box centres; rot: `[N, 3, 3]` box rotations; size:
            `[N, 3]` box sizes (float64).
        text: `[N, T]` text features or None; unit: the same, of unit norm.
        vl: `[N, D]` visual features or None.
        upright: the graph's z axis is the gravity axis.
    """

    ids: list[str]
    names: list[str]
    pos: np.ndarray
    rot: np.ndarray
    size: np.ndarray
    text: np.ndarray | None
    unit: np.ndarray | None
    vl: np.ndarray | None
    upright: bool

    @classmethod
    def of(cls, graph: SceneGraph) -> Boxes:
        """The nodes of `graph`."""
        text = None if graph.text is None else graph.text.double().numpy()
        return cls(
            ids=list(graph.ids),
            names=list(graph.names),
            pos=graph.pos.double().numpy(),
            rot=quat_to_matrix(graph.rot.double()).numpy(),
            size=graph.size.double().numpy(),
            text=text,
            unit=None if text is None else _unit(text),
            vl=None if graph.vl is None else graph.vl.double().numpy(),
            upright=bool(graph.meta.get(UPRIGHT)),
        )

    @property
    def num_nodes(self) -> int:
        return len(self.ids)

    def aabbs(self, T: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) `[N, 3]` of the axis-aligned boxes holding the boxes moved
        by the rigid `T` `[4, 4]` (None: where they are)."""
        R, c = self.rot, self.pos
        if T is not None:
            R, c = T[:3, :3] @ R, c @ T[:3, :3].T + T[:3, 3]
        half = 0.5 * np.abs(R) @ self.size[..., None]  # [N, 3, 1]
        return c - half[..., 0], c + half[..., 0]

    def stays_upright(self, T: np.ndarray | None) -> bool:
        """Whether the graph is upright after the move `T` (a tilt is not)."""
        return self.upright and (T is None or abs(float(T[2, 2]) - 1.0) <= 1e-6)


def aabbs(graph: SceneGraph) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) `[N, 3]` of the axis-aligned boxes holding the graph's boxes."""
    return Boxes.of(graph).aabbs()


def box_iou(
    lo0: np.ndarray, hi0: np.ndarray, lo1: np.ndarray, hi1: np.ndarray
) -> np.ndarray:
    """3D IoU `[M, N]` of axis-aligned boxes (0 where a box has no volume)."""
    inter = np.clip(
        np.minimum(hi0[:, None], hi1[None]) - np.maximum(lo0[:, None], lo1[None]),
        0.0,
        None,
    ).prod(-1)
    v0, v1 = (hi0 - lo0).prod(-1), (hi1 - lo1).prod(-1)
    union = v0[:, None] + v1[None] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def _norm(x: np.ndarray) -> np.ndarray:
    """Euclidean norm `[..., 1]` over the last axis: ``np.linalg.norm``'s sum
    of squares, without its checks (hot in a relocaliser's every frame)."""
    return np.sqrt(np.add.reduce(x * x, axis=-1, keepdims=True))


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.maximum(_norm(x), 1e-12)


def fuse_graphs(
    graphs: Sequence[SceneGraph],
    cfg: FusionConfig = FusionConfig(),  # noqa: B008 (frozen, a value)
) -> SceneGraph:
    """One submap of graphs already in one frame (module docstring).

    Features (vl, text) are kept when every graph has them at one width. Node ids
    are ``"<k>"`` in order of appearance; ``meta["members"]`` lists, per node,
    the ``(graph index, node id)`` pairs merged into it.
    """
    return fuse_boxes([Boxes.of(g) for g in graphs], None, cfg)


def fuse_boxes(
    parts: Sequence[Boxes],
    poses: Sequence[np.ndarray] | None = None,
    cfg: FusionConfig = FusionConfig(),  # noqa: B008 (frozen, a value)
) -> SceneGraph:
    """:func:`fuse_graphs` of graphs read once (:class:`Boxes`), each first
    moved by its pose `[4, 4]` in `poses` (None: already in one frame)."""
    if not parts:
        raise ValueError("fuse_graphs needs at least one graph")
    poses = [None] * len(parts) if poses is None else list(poses)
    # a part without nodes (a frame that saw nothing) has no say in the
    # features kept or in whether the submap is upright
    seen = [g for g in parts if g.num_nodes] or list(parts)
    keep = {
        key: all(getattr(g, key) is not None for g in seen)
        and len({getattr(g, key).shape[1] for g in seen}) == 1
        for key in ("vl", "text")
    }
    total = sum(g.num_nodes for g in parts)  # the submap's nodes, at most
    names: list[str] = []
    lo, hi = np.empty((total, 3)), np.empty((total, 3))
    feats = {
        key: np.empty((total, getattr(seen[0], key).shape[1])) if keep[key] else None
        for key in ("vl", "text")
    }
    count: list[int] = []
    members: list[list[tuple[int, str]]] = []
    # the submap's unit text vectors, renewed where a node changed (row-wise)
    unit = np.empty_like(feats["text"]) if keep["text"] else None
    stale: list[int] = []
    for k, (g, T) in enumerate(zip(parts, poses, strict=True)):
        if g.num_nodes == 0:
            continue
        glo, ghi = g.aabbs(T)
        gpos = (glo + ghi) / 2
        n = len(names)
        if n:
            centres = (lo[:n] + hi[:n]) / 2
            near = _norm(gpos[:, None] - centres[None])[..., 0]
            if keep["text"]:
                if stale:
                    unit[stale] = _unit(feats["text"][stale])
                    stale.clear()
                same = g.unit @ unit[:n].T >= cfg.text_thr
            else:
                same = np.equal.outer(np.array(g.names), np.array(names))
            ok = same & (near <= cfg.centre_dist)  # [m, n]
            cols = np.flatnonzero(ok.any(0))  # the IoU only where it can count
            score = np.full(ok.shape, -1.0)
            if cols.size:
                iou = box_iou(glo, ghi, lo[cols], hi[cols])  # [m, c]
                score[:, cols] = np.where(ok[:, cols] & (iou >= cfg.iou_thr), iou, -1.0)
        else:
            score = np.full((g.num_nodes, 0), -1.0)
        taken: set[int] = set()
        for i in np.argsort(-score.max(1, initial=-1.0), kind="stable"):
            row = score[i]
            if taken:
                row = row.copy()
                row[list(taken)] = -1.0
            j = int(row.argmax()) if row.size else -1
            if j >= 0 and row[j] >= 0:
                taken.add(j)
                w, c = count[j], count[j] + 1
                lo[j], hi[j] = np.minimum(lo[j], glo[i]), np.maximum(hi[j], ghi[i])
                for key, f in feats.items():
                    if f is not None:
                        f[j] = (f[j] * w + getattr(g, key)[i]) / c
                count[j] = c
                members[j].append((k, g.ids[i]))
                stale.append(j)
                continue
            s = len(names)
            stale.append(s)
            names.append(g.names[i])
            lo[s], hi[s] = glo[i], ghi[i]
            for key, f in feats.items():
                if f is not None:
                    f[s] = getattr(g, key)[i]
            count.append(1)
            members.append([(k, g.ids[i])])
    n = len(names)
    lo_a, hi_a = lo[:n], hi[:n]
    rot = torch.zeros(n, 4, dtype=torch.float64)
    rot[:, 3] = 1.0
    moved = [(g, T) for g, T in zip(parts, poses, strict=True) if g.num_nodes]
    upright = all(g.stays_upright(T) for g, T in moved or zip(parts, poses))
    return SceneGraph(
        ids=[str(k) for k in range(n)],
        names=names,
        pos=(lo_a + hi_a) / 2,
        vl=feats["vl"][:n] if keep["vl"] and n else None,
        text=feats["text"][:n] if keep["text"] and n else None,
        size=hi_a - lo_a,
        rot=rot,
        meta={
            "members": members,
            "observations": count,
            **({UPRIGHT: True} if upright else {}),
        },
    )
