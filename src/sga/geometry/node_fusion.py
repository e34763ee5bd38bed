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
count-weighted means. The fold runs compiled by numba (:func:`_fold`, 5x
faster than numpy's row operations on a relocaliser's window of 40 frames;
tested against a node-by-node reference, ``tests/geometry/test_node_fusion.py``).
Its text cosines may differ from numpy's in the last bit, which matters only
for a cosine exactly at the threshold.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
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


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.clip(np.linalg.norm(x, axis=1, keepdims=True), 1e-12, None)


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
    pairs = enumerate(zip(parts, poses, strict=True))
    shown = [(k, g, T) for k, (g, T) in pairs if g.num_nodes]
    seen = [g for _, g, _ in shown] or list(parts)
    keep = {
        key: all(getattr(g, key) is not None for g in seen)
        and len({getattr(g, key).shape[1] for g in seen}) == 1
        for key in ("vl", "text")
    }
    # every node's moved box, features and name (a number), part by part
    total = sum(g.num_nodes for g in seen)
    lo, hi = np.zeros((total, 3)), np.zeros((total, 3))
    starts = np.zeros(len(shown) + 1, dtype=np.int64)
    for p, (_, g, T) in enumerate(shown):
        starts[p + 1] = starts[p] + g.num_nodes
        lo[starts[p] : starts[p + 1]], hi[starts[p] : starts[p + 1]] = g.aabbs(T)

    def stacked(key: str) -> np.ndarray:
        """A feature of every node `[T, D]`, float64 (`[T, 0]` when not kept)."""
        if not keep["text" if key == "unit" else key] or not shown:
            return np.zeros((total, 0))
        rows = [
            _unit(g.text) if key == "unit" and g.unit is None else getattr(g, key)
            for _, g, _ in shown
        ]
        return np.ascontiguousarray(np.concatenate(rows), dtype=np.float64)

    every = [name for _, g, _ in shown for name in g.names]
    code = {name: c for c, name in enumerate(dict.fromkeys(every))}
    text, vl = stacked("text"), stacked("vl")
    into = np.zeros(total, dtype=np.int64)  # the submap node of every node
    count = np.zeros(total, dtype=np.int64)
    n = _fold_kernel()(
        starts, lo, hi, stacked("unit"), text, vl,
        np.array([code[x] for x in every], dtype=np.int64), keep["text"],
        cfg.text_thr, cfg.centre_dist, cfg.iou_thr, into, count,
    )  # fmt: skip
    names: list[str] = [""] * n
    members: list[list[tuple[int, str]]] = [[] for _ in range(n)]
    for (k, g, _), a in zip(shown, starts.tolist(), strict=False):
        for i, j in enumerate(into[a : a + g.num_nodes].tolist()):
            if not members[j]:
                names[j] = g.names[i]
            members[j].append((k, g.ids[i]))
    lo, hi = lo[:n], hi[:n]
    rot = torch.zeros(n, 4, dtype=torch.float64)
    rot[:, 3] = 1.0
    moved = [(g, T) for _, g, T in shown] or list(zip(parts, poses))
    upright = all(g.stays_upright(T) for g, T in moved)
    return SceneGraph(
        ids=[str(k) for k in range(n)],
        names=names,
        pos=(lo + hi) / 2,
        vl=vl[:n] if keep["vl"] and n else None,
        text=text[:n] if keep["text"] and n else None,
        size=hi - lo,
        rot=rot,
        meta={
            "members": members,
            "observations": count[:n].tolist(),
            **({UPRIGHT: True} if upright else {}),
        },
    )


def _fold(
    starts: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    unit: np.ndarray,
    text: np.ndarray,
    vl: np.ndarray,
    code: np.ndarray,
    by_text: bool,
    text_thr: float,
    centre_dist: float,
    iou_thr: float,
    into: np.ndarray,
    count: np.ndarray,
) -> int:
    """The fold of :func:`fuse_boxes` in place (plain loops, for numba): the
    nodes `[T]` of the parts ``starts[p]:starts[p + 1]``, with their boxes
    `lo`, `hi` `[T, 3]`, text `[T, Dt]` (`unit`: of unit norm), `vl` `[T, Dv]`
    and name `code` `[T]`, become the submap's first rows of `lo`, `hi`,
    `text`, `vl` and `count` (`unit` and `code` are overwritten too); `into`
    `[T]` gets each node's submap row.
    Returns the submap's nodes. A part's nodes take, best overlap first, the
    untaken node of the submap before it with the highest IoU (ties: the
    first) among those within `centre_dist` of alike text (`by_text`) or
    name, and of IoU at least `iou_thr`; the others are new nodes."""
    n = 0
    stale = np.zeros(len(lo), dtype=np.bool_)  # rows whose unit text is old
    for p in range(len(starts) - 1):
        a, m = starts[p], starts[p + 1] - starts[p]
        # the part's own rows, read before the submap's new rows replace them
        plo, phi = lo[a : a + m].copy(), hi[a : a + m].copy()
        ptext, pvl = text[a : a + m].copy(), vl[a : a + m].copy()
        punit, pcode = unit[a : a + m].copy(), code[a : a + m].copy()
        if by_text:
            for j in range(n):
                if stale[j]:
                    s = 0.0
                    for d in range(text.shape[1]):
                        s += text[j, d] * text[j, d]
                    s = max(np.sqrt(s), 1e-12)
                    for d in range(text.shape[1]):
                        unit[j, d] = text[j, d] / s
                    stale[j] = False
        score = np.full((m, n), -1.0)
        best = np.full(m, -1.0)
        for i in range(m):
            for j in range(n):
                dist = 0.0
                for d in range(3):
                    x = (plo[i, d] + phi[i, d]) / 2 - (lo[j, d] + hi[j, d]) / 2
                    dist += x * x
                if not np.sqrt(dist) <= centre_dist:
                    continue
                if by_text:
                    if not np.dot(punit[i], unit[j]) >= text_thr:
                        continue
                elif pcode[i] != code[j]:
                    continue
                inter, v0, v1 = 1.0, 1.0, 1.0
                for d in range(3):
                    side = min(phi[i, d], hi[j, d]) - max(plo[i, d], lo[j, d])
                    inter *= max(side, 0.0)
                    v0 *= phi[i, d] - plo[i, d]
                    v1 *= hi[j, d] - lo[j, d]
                union = v0 + v1 - inter
                iou = inter / union if union > 0 else 0.0
                if iou >= iou_thr:
                    score[i, j] = iou
                    best[i] = max(best[i], iou)
        taken = np.zeros(n, dtype=np.bool_)
        added = n
        for i in np.argsort(-best, kind="mergesort"):  # stable: ties in order
            j, top = -1, -1.0
            for c in range(n):
                if not taken[c] and score[i, c] > top:
                    j, top = c, score[i, c]
            if j >= 0:  # merged: the union box, count-weighted mean features
                taken[j] = True
                w = count[j]
                for d in range(3):
                    lo[j, d] = min(lo[j, d], plo[i, d])
                    hi[j, d] = max(hi[j, d], phi[i, d])
                for d in range(text.shape[1]):
                    text[j, d] = (text[j, d] * w + ptext[i, d]) / (w + 1)
                for d in range(vl.shape[1]):
                    vl[j, d] = (vl[j, d] * w + pvl[i, d]) / (w + 1)
            else:  # a new node, in the next free row
                j = added
                added += 1
                lo[j], hi[j], text[j], vl[j] = plo[i], phi[i], ptext[i], pvl[i]
                unit[j], code[j] = punit[i], pcode[i]
            count[j] += 1
            stale[j] = True
            into[a + i] = j
        n = added
    return n


def compile_fold() -> None:
    """Compile the fold now (numba: about 4 s once, then 0.3 s to load it from
    its cache in each process), not in the first fusion: a relocaliser with a
    window calls it at construction."""
    one = np.ones((1, 3))
    part = Boxes(
        ["0"], ["a"], 0 * one, np.eye(3)[None], one, one, one / 3**0.5, None, False
    )
    fuse_boxes([part, part])


@functools.cache
def _fold_kernel() -> Callable[..., int]:
    """:func:`_fold` compiled by numba (the plain loops without numba)."""
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a dependency; kept optional
        return _fold
    return numba.njit(cache=True, nogil=True)(_fold)
