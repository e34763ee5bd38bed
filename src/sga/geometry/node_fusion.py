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

import numpy as np
import torch

from sga.data.scene_graph import SceneGraph, quat_to_matrix
from sga.geometry.fusion import FusionConfig


def aabbs(graph: SceneGraph) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) `[N, 3]` of the axis-aligned boxes holding the graph's boxes."""
    R = quat_to_matrix(graph.rot.double()).numpy()  # [N, 3, 3]
    half = 0.5 * np.abs(R) @ graph.size.double().numpy()[..., None]  # [N, 3, 1]
    c = graph.pos.double().numpy()
    return c - half[..., 0], c + half[..., 0]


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


def _text(graph: SceneGraph) -> np.ndarray | None:
    if graph.text is None:
        return None
    t = graph.text.double().numpy()
    return t / np.clip(np.linalg.norm(t, axis=1, keepdims=True), 1e-12, None)


def fuse_graphs(
    graphs: Sequence[SceneGraph],
    cfg: FusionConfig = FusionConfig(),  # noqa: B008 (frozen, a value)
) -> SceneGraph:
    """One submap of graphs already in one frame (module docstring).

    Features (vl, text) are kept when every graph has them at one width. Node ids
    are ``"<k>"`` in order of appearance; ``meta["members"]`` lists, per node,
    the ``(graph index, node id)`` pairs merged into it.
    """
    if not graphs:
        raise ValueError("fuse_graphs needs at least one graph")
    keep = {
        key: all(getattr(g, key) is not None for g in graphs)
        and len({getattr(g, key).shape[1] for g in graphs}) == 1
        for key in ("vl", "text")
    }
    names: list[str] = []
    pos: list[np.ndarray] = []
    lo: list[np.ndarray] = []
    hi: list[np.ndarray] = []
    count: list[int] = []
    feats: dict[str, list[np.ndarray]] = {"vl": [], "text": []}
    members: list[list[tuple[int, str]]] = []
    for k, g in enumerate(graphs):
        if g.num_nodes == 0:
            continue
        glo, ghi = aabbs(g)
        gpos = (glo + ghi) / 2
        gtext = _text(g)
        if names:
            M = np.stack(lo), np.stack(hi)
            iou = box_iou(glo, ghi, *M)  # [n, S]
            near = np.linalg.norm(gpos[:, None] - np.stack(pos)[None], axis=-1)
            if gtext is not None and keep["text"]:
                st = np.stack(feats["text"])
                st = st / np.clip(
                    np.linalg.norm(st, axis=1, keepdims=True), 1e-12, None
                )
                same = gtext @ st.T >= cfg.text_thr
            else:
                same = np.equal.outer(np.array(g.names), np.array(names))
            score = np.where(
                same & (near <= cfg.centre_dist) & (iou >= cfg.iou_thr), iou, -1.0
            )
        else:
            score = np.full((g.num_nodes, 0), -1.0)
        taken: set[int] = set()
        for i in np.argsort(-score.max(1, initial=-1.0), kind="stable"):
            row = score[i].copy()
            row[list(taken)] = -1.0
            j = int(row.argmax()) if row.size else -1
            if j >= 0 and row[j] >= 0:
                taken.add(j)
                w, c = count[j], count[j] + 1
                lo[j], hi[j] = np.minimum(lo[j], glo[i]), np.maximum(hi[j], ghi[i])
                pos[j] = (lo[j] + hi[j]) / 2
                for key in ("vl", "text"):
                    if keep[key]:
                        f = getattr(g, key)[i].double().numpy()
                        feats[key][j] = (feats[key][j] * w + f) / c
                count[j] = c
                members[j].append((k, g.ids[i]))
                continue
            names.append(g.names[i])
            pos.append((glo[i] + ghi[i]) / 2)
            lo.append(glo[i])
            hi.append(ghi[i])
            count.append(1)
            for key in ("vl", "text"):
                if keep[key]:
                    feats[key].append(getattr(g, key)[i].double().numpy())
            members.append([(k, g.ids[i])])
    n = len(names)
    lo_a = np.stack(lo) if n else np.zeros((0, 3))
    hi_a = np.stack(hi) if n else np.zeros((0, 3))
    rot = torch.zeros(n, 4, dtype=torch.float64)
    rot[:, 3] = 1.0
    return SceneGraph(
        ids=[str(k) for k in range(n)],
        names=names,
        pos=(lo_a + hi_a) / 2,
        vl=np.stack(feats["vl"]) if keep["vl"] and n else None,
        text=np.stack(feats["text"]) if keep["text"] and n else None,
        size=hi_a - lo_a,
        rot=rot,
        meta={
            "members": members,
            "observations": count,
            **({"upright": True} if all(g.meta.get("upright") for g in graphs) else {}),
        },
    )
