"""A scene graph as a `networkx.DiGraph` and back: one node per object with its
attributes, the edges with theirs. N: nodes, E: edges.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch

from sga.data.errors import DataError
from sga.data.scene_graph import SceneGraph

FEATURES = ("pos", "size", "rot", "vl", "text")


def to_networkx(graph: SceneGraph) -> Any:
    """The graph as a `networkx.DiGraph` (see the module docstring).

    Node attributes: `name` (str), `index` (int, position in the graph), `pos`,
    `size`, `rot`, `vl`, `text` (numpy rows; `vl`/`text` absent when the graph has
    none). Edge attributes: `index` (column of `edge_index`) and, when the graph
    has them, the JSON edge attributes. Graph attributes: `meta` (a deep copy),
    `features` (which of vl/text exist), `has_edges`, `has_edge_attrs`.

    Raises:
        DataError: `edge_index` holds the same directed edge twice (a DiGraph
            cannot represent that).
    """
    import networkx as nx

    g = nx.DiGraph()
    present = [k for k in ("vl", "text") if getattr(graph, k) is not None]
    g.graph.update(
        meta=copy.deepcopy(graph.meta),
        features=present,
        has_edges=graph.edge_index is not None,
        has_edge_attrs=graph.edge_attrs is not None,
    )
    arrays = {
        k: getattr(graph, k).numpy() for k in FEATURES if getattr(graph, k) is not None
    }
    for i, (nid, name) in enumerate(zip(graph.ids, graph.names)):
        g.add_node(
            nid, name=name, index=i, **{k: a[i].copy() for k, a in arrays.items()}
        )
    if graph.edge_index is not None:
        for e, (j, i) in enumerate(graph.edge_index.t().tolist()):
            u, v = graph.ids[j], graph.ids[i]
            if g.has_edge(u, v):
                raise DataError(f"edge {u} -> {v} appears twice", field="edge_index")
            attrs = (
                {} if graph.edge_attrs is None else copy.deepcopy(graph.edge_attrs[e])
            )
            g.add_edge(u, v, index=e, **attrs)
    return g


def _stack(rows: list[np.ndarray], name: str, n: int) -> np.ndarray | None:
    if not rows:
        return None
    if len(rows) != n:
        raise DataError(f"{len(rows)} of {n} nodes carry '{name}'", field=name)
    return np.stack([np.asarray(r) for r in rows])


def from_networkx(g: Any) -> SceneGraph:
    """A SceneGraph from a networkx graph (the inverse of :func:`to_networkx`).

    Any (Di)Graph works whose nodes carry `pos` (3 numbers); `name`, `size`,
    `rot`, `vl`, `text` are optional (all nodes or none). Node order follows the
    `index` attribute when every node has one, else iteration order; edges the
    same. An undirected graph gives both directions of each edge.
    """
    nodes = list(g.nodes(data=True))
    if nodes and all("index" in d for _, d in nodes):
        nodes.sort(key=lambda nd: nd[1]["index"])
    n = len(nodes)
    ids = [str(k) for k, _ in nodes]
    for k, d in nodes:
        if "pos" not in d:
            raise DataError("node has no 'pos'", sample=str(k), field="pos")
    cols = {
        key: _stack([d[key] for _, d in nodes if key in d], key, n) for key in FEATURES
    }
    if n == 0:
        cols["pos"] = np.zeros((0, 3))
    index = {k: i for i, (k, _) in enumerate(nodes)}
    edges = list(g.edges(data=True))
    if edges and all("index" in d for _, _, d in edges):
        edges.sort(key=lambda e: e[2]["index"])
    src, dst, attrs = [], [], []
    directed = g.is_directed()
    for u, v, d in edges:
        pairs = [(u, v)] if directed else [(u, v), (v, u)]
        for a, b in pairs:
            src.append(index[a])
            dst.append(index[b])
            attrs.append({k: copy.deepcopy(x) for k, x in d.items() if k != "index"})
    has_edges = g.graph.get("has_edges", bool(edges))
    keep_attrs = g.graph.get("has_edge_attrs", False)
    return SceneGraph(
        ids=ids,
        names=[str(d.get("name", "")) for _, d in nodes],
        pos=cols["pos"],
        vl=cols["vl"],
        text=cols["text"],
        size=cols["size"],
        rot=cols["rot"],
        edge_index=torch.tensor([src, dst], dtype=torch.long).reshape(2, -1)
        if has_edges
        else None,
        edge_attrs=attrs if keep_attrs else None,
        meta=copy.deepcopy(g.graph.get("meta", {})),
    )
