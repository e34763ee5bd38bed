"""One scene graph as the models read it: a PyG ``Data``, batched by PyG.

N: nodes, E: edges, B: graphs, Dv/Dt: visual/text feature widths.

The one path from a file to a model is ``SceneGraph`` (:mod:`sga.data.scene_graph`)
-> :func:`graph_data` (one graph) or :func:`sga.data.pair.to_graph_pair` (two
graphs and their correspondences) -> ``Batch.from_data_list``
(:func:`batch_graphs`, one graph without it; :func:`sga.data.pair.collate`).
A graph's fields:

- ``pos`` `[N, 3]`, ``size`` `[N, 3]` (box extents), ``vl`` `[N, Dv]`,
  ``text`` `[N, Dt]`, all float32; ``edge_index`` `[2, E]` (source j -> centre i);
- ``vl_mask`` / ``text_mask`` `[N]` bool where a modality is missing (False on
  the nodes without it; its rows are zeros).

Read the fields by key (``g["size"]``): ``g.size`` is PyG's own method.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import torch
from torch_geometric.data import Batch, Data

from sga.data.errors import DataError
from sga.data.scene_graph import (
    KNN_K,
    KNN_MAX_DIST,
    MODALITIES,
    SceneGraph,
    knn_edges,
)

NODE_KEYS = ("pos", "vl", "text", "size")  # the node fields the encoders read


def graph_data(
    graph: SceneGraph,
    k: int = KNN_K,
    max_dist: float | None = KNN_MAX_DIST,
    dims: dict[str, int] | None = None,
    masks: Iterable[str] = (),
) -> Data:
    """One scene graph as a PyG ``Data`` with kNN edges (``k``, ``max_dist``).

    Args:
        graph: the scene graph.
        k: neighbours per node of the kNN edges.
        max_dist: longest edge in metres (None: no limit).
        dims: the width of a modality the graph lacks (None or 0 columns): it
            becomes zeros of that width with a False ``{name}_mask``.
        masks: modalities that get a ``{name}_mask`` even where the graph has
            them (all True): a pair needs both sides' masks when one lacks it.

    Raises:
        DataError: a modality the graph lacks, with no width in `dims`.
    """
    dims = dims or {}
    masks = set(masks)
    n = graph.num_nodes
    pos = graph.pos.float()
    out: dict[str, Any] = {"pos": pos, "size": graph.size.float()}
    for name in MODALITIES:
        absent = not graph.has(name)
        if absent and name not in dims:
            raise DataError(
                f"the graph has no {name} features and no width is given",
                field=name,
                path=graph.meta.get("source"),
            )
        out[name] = (
            torch.zeros(n, int(dims[name])) if absent else getattr(graph, name).float()
        )
        if absent or name in masks:
            out[f"{name}_mask"] = torch.full((n,), not absent)
    out["edge_index"] = knn_edges(pos, k, max_dist)
    return Data(**out)


def batch_graphs(graphs: Sequence[Data], device: torch.device | str = "cpu") -> Data:
    """Graphs in one PyG batch (``Batch.from_data_list``: edge indices offset,
    ``batch`` `[sum N]` and ``ptr`` `[B + 1]` added) on `device`.

    Only the node fields the encoders read (:data:`NODE_KEYS`), the modality
    masks and the edges are kept. Where one graph has a ``vl_mask`` /
    ``text_mask``, every graph gets one (all True where it has the features),
    so that the encoder reads a missing modality as missing, as it does in a
    pair (:func:`sga.data.pair.to_graph_pair`). One graph becomes a ``Data``
    with the same fields (``batch`` zeros, ``ptr`` ``[0, N]``; no
    ``num_graphs``), without PyG's collate: a relocaliser's frame is one graph,
    and the collate took most of the time of encoding a small one. Its tensors
    may be the input's own (not copies) where no conversion was needed.
    """
    masks = [f"{m}_mask" for m in MODALITIES if any(f"{m}_mask" in g for g in graphs)]
    kept = []
    for g in graphs:
        n = g["pos"].shape[0]
        fields = {key: g[key].float() for key in NODE_KEYS if g.get(key) is not None}
        for key in masks:
            given = g.get(key)
            fields[key] = torch.ones(n, dtype=torch.bool) if given is None else given
        kept.append(Data(edge_index=g["edge_index"].long(), **fields))
    if len(kept) == 1:
        one, n = kept[0], graphs[0]["pos"].shape[0]
        one["batch"] = torch.zeros(n, dtype=torch.long)
        one["ptr"] = torch.tensor([0, n])
        return one.to(device)
    return Batch.from_data_list(kept).to(device)


def node_masks(flat: Any, side: str = "") -> dict[str, Any]:
    """The modality masks of a flat batch (:func:`batch_graphs`; of graph
    `side` "0" / "1" of a pair batch) as the encoders' keyword arguments
    (``vl_mask=...``), bool."""
    return {
        f"{m}_mask": flat[f"{m}_mask{side}"].bool()
        for m in MODALITIES
        if flat.get(f"{m}_mask{side}") is not None
    }


def side_graphs(batch: Any, side: int | str) -> list[Data]:
    """Graph 0 or 1 of every pair of a GraphPair batch, as loose graphs (node
    fields of :data:`NODE_KEYS` and edges)."""
    s = str(side)
    ptr = batch[f"pos{s}_ptr"].tolist()
    index = batch[f"pos{s}_batch"]
    ei = batch[f"edge_index{s}"]
    owner = index[ei[1]] if ei.numel() else ei.new_zeros(0)
    out: list[Data] = []
    for b in range(len(ptr) - 1):
        a, z = ptr[b], ptr[b + 1]
        fields = {
            key: batch[f"{key}{s}"][a:z]
            for key in NODE_KEYS
            if batch.get(f"{key}{s}") is not None
        }
        out.append(Data(edge_index=ei[:, owner == b] - a, **fields))
    return out


def to_pyg(
    graph: SceneGraph, k: int = KNN_K, max_dist: float | None = KNN_MAX_DIST
) -> Any:
    """One graph as `torch_geometric.data.Data` (float32).

    Fields: `pos` `[N, 3]`, `x` `[N, Dv + Dt]` (vl and text concatenated, the
    parts that exist; `[N, 0]` when neither does), `vl` `[N, Dv]`, `text`
    `[N, Dt]`, `box_size` `[N, 3]` (`Data.size` is a method), `rot` `[N, 4]`,
    `edge_index` `[2, E]` (the graph's, or kNN edges built with `k`/`max_dist`
    when it has none), `ids`, `names`.
    """
    from torch_geometric.data import Data

    pos = graph.pos.float()
    parts = [
        getattr(graph, f).float()
        for f in ("vl", "text")
        if getattr(graph, f) is not None
    ]
    ei = (
        graph.edge_index
        if graph.edge_index is not None
        else knn_edges(pos, k, max_dist)
    )
    data = Data(
        x=torch.cat(parts, dim=1) if parts else pos.new_zeros(len(pos), 0),
        pos=pos,
        box_size=graph.size.float(),
        rot=graph.rot.float(),
        edge_index=ei.clone(),
        num_nodes=graph.num_nodes,
    )
    for f in ("vl", "text"):
        if getattr(graph, f) is not None:
            data[f] = getattr(graph, f).float()
    data.ids, data.names = list(graph.ids), list(graph.names)
    return data
