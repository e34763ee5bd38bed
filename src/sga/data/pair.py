"""Pairs of scene graphs as PyG data. B: pairs, M/N: nodes of graph 0/1, D: features."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch_geometric.data import Batch, Data
from torch_geometric.utils import to_dense_batch

from sga.data.errors import DataError
from sga.data.graph import graph_data, to_pyg
from sga.data.scene_graph import (
    KNN_K,
    KNN_MAX_DIST,
    MODALITIES,
    SceneGraph,
    knn_edges,
)

TASKS = ("f2s", "s2s")
GROUPS = ("self", "cross", "open_vocab", "subscan")
FOLLOW_BATCH = ["pos0", "pos1"]


class GraphPair(Data):
    """Two scene graphs and their ground-truth node correspondences.

    Fields (graph 0 = query/frame, graph 1 = map/scan):
        pos0 `[M, 3]`, vl0 `[M, Dv]`, text0 `[M, Dt]`, size0 `[M, 3]`,
        edge_index0 `[2, E0]` (source j -> centre i); the same with suffix 1.
        matches0 `[M]` long: index into graph 1 of the *same pair* or -1 for no
        match. Several nodes of graph 0 may point at one node of graph 1
        (many-to-one). matches0 is deliberately not offset when batching: -1 must
        stay -1 and the dense helpers index per pair; use :func:`flat_matches0`
        for indices into the concatenated graph-1 nodes of a batch.
        Optional `vl_mask0` `[M]` bool (and `text_mask0`, `vl_mask1`, ...): False
        where a node has no such feature (its row of `vl0` is then ignored);
        absent = every node has it (:func:`drop_modalities`).
        Metadata: task (`f2s`/`s2s`), group (`self`/`cross`/`open_vocab`/
        `subscan`), scene0, scene1, frame_id (str), overlap_ratio (float).

    Batch with ``Batch.from_data_list(pairs, follow_batch=FOLLOW_BATCH)`` (the
    DataModule's loaders do this): it adds ``pos0_batch`` and ``pos1_batch``.
    """

    def __inc__(self, key: str, value: Any, *args, **kwargs) -> Any:
        if key == "edge_index0":
            return self.pos0.size(0)
        if key == "edge_index1":
            return self.pos1.size(0)
        if key == "matches0":
            return 0
        return super().__inc__(key, value, *args, **kwargs)

    def __cat_dim__(self, key: str, value: Any, *args, **kwargs) -> Any:
        if key in ("edge_index0", "edge_index1"):
            return -1
        return super().__cat_dim__(key, value, *args, **kwargs)

    @property
    def num_nodes(self) -> int | None:  # graph 0 drives PyG's node count
        if "pos0" in self._store:
            return int(self.pos0.size(0))
        return super().num_nodes

    @num_nodes.setter
    def num_nodes(self, n: int | None) -> None:
        self._store.num_nodes = n


def collate(pairs: list[GraphPair]) -> Batch:
    """Batch pairs with `follow_batch` for both graphs (adds `pos0_batch`, ...)."""
    return Batch.from_data_list(pairs, follow_batch=FOLLOW_BATCH)


def pair_count(batch: Batch) -> int:
    """Pairs in a batch of GraphPairs, from either collate (:func:`collate` or
    :meth:`sga.data.cache.PairCache.batch`)."""
    return int(batch["pos0_ptr"].numel()) - 1


def _check_modality(name: str) -> None:
    if name not in MODALITIES:
        raise ValueError(f"unknown modality {name!r}; expected one of {MODALITIES}")


def remove_modalities(batch: Batch, names: tuple[str, ...] | list[str]) -> Batch:
    """Mark modalities `names` absent in both graphs of every pair (in place).

    Their features are zeroed and `{name}_mask0`/`{name}_mask1` set to False,
    so that nothing of them can reach a model or a baseline.
    """
    for name in names:
        _check_modality(name)
        for side in "01":
            x = batch[f"{name}{side}"]
            batch[f"{name}{side}"] = torch.zeros_like(x)
            batch[f"{name}_mask{side}"] = torch.zeros(
                x.shape[0], dtype=torch.bool, device=x.device
            )
    return batch


def check_modality_probs(probs: dict[str, float]) -> dict[str, float]:
    """Validated modality dropout probabilities (see :func:`drop_modalities`)."""
    out = {}
    for name, p in probs.items():
        _check_modality(name)
        if not 0.0 <= float(p) <= 1.0:
            raise ValueError(f"dropout probability of {name} must be in [0, 1]")
        out[name] = float(p)
    if sum(out.values()) > 1.0 + 1e-9:
        raise ValueError("modality dropout probabilities must sum to at most 1")
    return out


def drop_modalities(
    batch: Batch, probs: dict[str, float], generator: torch.Generator | None = None
) -> Batch:
    """Modality dropout (in place): each pair loses modality `m` from both graphs
    with probability `probs[m]`, at most one modality per pair (the others
    present), by setting `{m}_mask0`/`{m}_mask1` False on its nodes.

    Args:
        batch: a collated batch (:func:`collate`).
        probs: `{modality: probability}` over :data:`MODALITIES`; the
            probabilities sum to at most 1 (the rest: drop nothing).
        generator: random source (default: torch's global one).
    """
    u = torch.rand(pair_count(batch), generator=generator)  # one draw per pair
    lo = 0.0
    for name, p in check_modality_probs(probs).items():
        drop = (u >= lo) & (u < lo + p)  # [B]
        lo += p
        for side in "01":
            owner = batch[f"pos{side}_batch"]
            keep = ~drop.to(owner.device)[owner]  # [n]
            old = batch.get(f"{name}_mask{side}")
            batch[f"{name}_mask{side}"] = keep if old is None else old & keep
    return batch


def _counts(batch: Batch, side: int) -> torch.Tensor:
    """Nodes per pair `[B]` of one side."""
    ptr = batch[f"pos{side}_ptr"]
    return ptr[1:] - ptr[:-1]


def rebuild_edges(batch: Batch, k: int, max_dist: float | None) -> Batch:
    """A copy of `batch` whose graphs carry kNN edges made with `k` and `max_dist`
    (:func:`sga.data.scene_graph.knn_edges`, per graph), for a model trained on
    other edges than the data were built with."""
    out = batch.clone()
    for side in (0, 1):
        pos, ptr = batch[f"pos{side}"], batch[f"pos{side}_ptr"].tolist()
        parts = [
            knn_edges(pos[a:b], k=k, max_dist=max_dist) + a
            for a, b in zip(ptr[:-1], ptr[1:])
        ]
        out[f"edge_index{side}"] = (
            torch.cat(parts, dim=1)
            if parts
            else torch.empty(2, 0, dtype=torch.long, device=pos.device)
        )
    return out


def flat_matches0(batch: Batch) -> torch.Tensor:
    """matches0 as indices into the concatenated graph-1 nodes (-1 stays -1)."""
    m = batch.matches0
    off = batch.pos1_ptr[:-1][batch.pos0_batch]
    return torch.where(m >= 0, m + off, m)


def to_dense(
    x: torch.Tensor, index: torch.Tensor, ptr: torch.Tensor, fill: float = 0.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Flat rows `[sum N, *]` as `[B, Nmax, *]` + bool mask `[B, Nmax]`.

    PyG's ``to_dense_batch``, with the batch size and the largest graph taken
    from `ptr` (`index` is the sorted graph of each row), and empty batches (no
    graph, or no node) answered with `[B, 0, *]`, where PyG's raises.
    """
    b = ptr.numel() - 1
    counts = ptr[1:] - ptr[:-1]
    nmax = int(counts.max()) if b > 0 and counts.numel() else 0
    if nmax == 0:
        mask = torch.zeros(b, 0, dtype=torch.bool, device=x.device)
        return x.new_full((b, 0, *x.shape[1:]), fill), mask
    return to_dense_batch(x, index, fill_value=fill, max_num_nodes=nmax, batch_size=b)


def dense_batch(
    batch: Batch, keys: tuple[str, ...] = ("pos", "vl", "text", "size")
) -> dict[str, torch.Tensor]:
    """Pad a batch of pairs to dense tensors.

    Returns `{key}0 [B, M, D]`, `{key}1 [B, N, D]` for each present key,
    `mask0 [B, M]`, `mask1 [B, N]` (True = real node) and `matches0 [B, M]`
    (-1 for no match and for padding).
    """
    out: dict[str, torch.Tensor] = {}
    for side in (0, 1):
        index, ptr = batch[f"pos{side}_batch"], batch[f"pos{side}_ptr"]
        for key in keys:
            name = f"{key}{side}"
            if name in batch and batch[name] is not None:
                out[name], out[f"mask{side}"] = to_dense(batch[name], index, ptr)
    m, _ = to_dense(batch.matches0, batch.pos0_batch, batch.pos0_ptr, fill=-1)
    out["matches0"] = m
    return out


def to_graph_pair(
    graph0: SceneGraph,
    graph1: SceneGraph,
    matches0: torch.Tensor | np.ndarray | None = None,
    k: int = KNN_K,
    max_dist: float | None = KNN_MAX_DIST,
    dims: dict[str, int] | None = None,
) -> Any:
    """A :class:`~sga.data.pair.GraphPair` of two graphs (kNN edges built here).

    A graph without vl or text features (None or 0 columns) gets zeros of the
    other graph's width (or `dims[name]`) and a False `{name}_mask` on its nodes
    (the other graph's mask is True): a model with ``learn_missing`` reads the
    feature as absent, one without refuses it. `matches0` `[M]` (index into
    graph 1, -1 = none) defaults to all -1.

    Raises:
        DataError: a modality neither graph has, with no width in `dims`.
    """
    dims = dict(dims or {})
    graphs = (graph0, graph1)
    for name in MODALITIES:  # a modality one graph lacks: the other's width
        have = [g for g in graphs if g.has(name)]
        if have and len(have) < 2:
            dims[name] = int(getattr(have[0], name).shape[1])
        elif not have and name not in dims:
            raise DataError(f"neither graph has {name} features", field=name)
    masks = [name for name in MODALITIES if not all(g.has(name) for g in graphs)]
    a, b = (graph_data(g, k, max_dist, dims, masks) for g in graphs)
    m = (
        torch.full((graph0.num_nodes,), -1, dtype=torch.long)
        if matches0 is None
        else torch.as_tensor(np.asarray(matches0), dtype=torch.long).reshape(-1)
    )
    if m.numel() != graph0.num_nodes:
        raise DataError(
            f"{m.numel()} matches for {graph0.num_nodes} nodes", field="matches0"
        )
    return GraphPair(
        **{f"{key}0": v for key, v in a.to_dict().items()},
        **{f"{key}1": v for key, v in b.to_dict().items()},
        matches0=m,
    )


def _present(pair: Any, name: str, side: str) -> torch.Tensor | None:
    """A side's features of a modality, None where it has none (absent or all
    masked as missing: :func:`to_graph_pair`)."""
    if f"{name}{side}" not in pair:
        return None
    mask = pair.get(f"{name}_mask{side}")
    if mask is not None and not bool(mask.any()):
        return None
    return pair[f"{name}{side}"]


def graphs_from_pair(pair: Any) -> tuple[SceneGraph, SceneGraph, torch.Tensor]:
    """(graph0, graph1, matches0 `[M]`) of one :class:`~sga.data.pair.GraphPair`.

    Node ids are the indices ("0", "1", ...); names are empty (pairs carry none).
    """
    out = []
    for s in (0, 1):
        pos = pair[f"pos{s}"]
        n = pos.shape[0]
        out.append(
            SceneGraph(
                ids=[str(i) for i in range(n)],
                names=[""] * n,
                pos=pos,
                vl=_present(pair, "vl", s),
                text=_present(pair, "text", s),
                size=pair[f"size{s}"] if f"size{s}" in pair else None,
                edge_index=pair[f"edge_index{s}"] if f"edge_index{s}" in pair else None,
                meta={
                    k: pair[k]
                    for k in ("task", "group", f"scene{s}", "frame_id")
                    if k in pair
                },
            )
        )
    return out[0], out[1], pair.matches0.clone()


def split_pair(pair: Any) -> tuple[Any, Any, torch.Tensor]:
    """A GraphPair as two plain PyG `Data` graphs (`x` = vl ++ text) + matches0."""
    g0, g1, m = graphs_from_pair(pair)
    return to_pyg(g0), to_pyg(g1), m
