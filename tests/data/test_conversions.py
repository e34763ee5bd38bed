"""SceneGraph <-> networkx (exact), Spark-DSG (optional), PyG exports."""

from __future__ import annotations

import json

import networkx as nx
import numpy as np
import pytest
import torch
from torch_geometric.data import Data

from sga.data.errors import DataError
from sga.data.graph import batch_graphs, graph_data, to_pyg
from sga.data.io import (
    from_networkx,
    read_scene_graph,
    read_topology_map,
    to_networkx,
    to_spark_dsg,
)
from sga.data.pair import (
    collate,
    dense_batch,
    graphs_from_pair,
    rebuild_edges,
    split_pair,
    to_graph_pair,
)
from sga.data.scene_graph import SceneGraph


def _graph(n: int = 6, seed: int = 0, vl_dim: int = 16, text_dim: int = 8):
    rng = np.random.default_rng(seed)
    g = SceneGraph(
        ids=[f"n{i}" for i in range(n)],
        names=[f"obj{i % 3}" for i in range(n)],
        pos=rng.normal(size=(n, 3)),
        vl=rng.normal(size=(n, vl_dim)),
        text=rng.normal(size=(n, text_dim)).astype(np.float32),
        size=rng.random((n, 3)),
        meta={"scene": "s0", "nested": {"a": [1, 2]}},
    )
    g.knn_edges(k=2, max_dist=None)
    return g


def assert_same(a: SceneGraph, b: SceneGraph) -> None:
    assert a.ids == b.ids and a.names == b.names and a.meta == b.meta
    for f in ("pos", "vl", "text", "size", "rot", "edge_index"):
        x, y = getattr(a, f), getattr(b, f)
        assert (x is None) == (y is None), f
        if x is not None:
            assert x.dtype == y.dtype, f
            assert torch.equal(x, y), f
    assert a.edge_attrs == b.edge_attrs


def test_networkx_round_trip_is_exact():
    g = _graph()
    nxg = to_networkx(g)
    assert isinstance(nxg, nx.DiGraph)
    assert nxg.number_of_nodes() == 6 and nxg.number_of_edges() == g.edge_index.shape[1]
    j, i = g.edge_index[:, 0].tolist()
    assert nxg.has_edge(g.ids[j], g.ids[i])  # row 0 = source j -> centre i
    np.testing.assert_array_equal(nxg.nodes["n2"]["pos"], g.pos[2].numpy())
    assert_same(from_networkx(nxg), g)


def test_networkx_round_trip_of_the_real_map(real_topology_map):
    g = read_topology_map(real_topology_map)
    back = from_networkx(to_networkx(g))
    assert_same(back, g)  # edge attributes (distance, direction, key) included


def test_networkx_round_trip_without_features_or_edges():
    g = SceneGraph(ids=["a", "b"], names=["x", "y"], pos=np.eye(3)[:2])
    assert_same(from_networkx(to_networkx(g)), g)
    empty = SceneGraph(ids=[], names=[], pos=np.zeros((0, 3)))
    assert from_networkx(to_networkx(empty)).num_nodes == 0


def test_from_a_plain_networkx_graph():
    G = nx.Graph()
    G.add_node("a", pos=[0.0, 0.0, 0.0], name="chair")
    G.add_node("b", pos=[1.0, 0.0, 0.0], name="table")
    G.add_edge("a", "b")
    g = from_networkx(G)
    assert g.ids == ["a", "b"] and g.names == ["chair", "table"]
    assert g.edge_index.tolist() == [[0, 1], [1, 0]]  # undirected: both directions
    assert g.vl is None
    G.add_node("c")
    with pytest.raises(DataError, match="pos"):
        from_networkx(G)


def test_duplicate_directed_edges_are_refused():
    g = _graph()
    g.edge_index = torch.cat([g.edge_index, g.edge_index[:, :1]], dim=1)
    with pytest.raises(DataError, match="twice"):
        to_networkx(g)


def test_to_pyg_shapes():
    g = _graph(n=5, vl_dim=16, text_dim=8)
    d = to_pyg(g)
    assert isinstance(d, Data)
    assert d.num_nodes == 5
    assert d.x.shape == (5, 24) and d.x.dtype == torch.float32
    assert (
        d.pos.shape == (5, 3) and d.box_size.shape == (5, 3) and d.rot.shape == (5, 4)
    )
    assert torch.equal(d.edge_index, g.edge_index)
    torch.testing.assert_close(d.x[:, :16], g.vl.float())
    g.edge_index = None
    d = to_pyg(g, k=2, max_dist=None)
    assert d.edge_index.shape == (2, 10)  # kNN built: 2 per node


@pytest.mark.parametrize("modality_mask", [False, True])
def test_one_graph_batches_as_pyg_collates_it(modality_mask):
    """batch_graphs of one graph (its fast path) gives the fields, values and
    dtypes of PyG's collate of that graph, a modality mask included."""
    from torch_geometric.data import Batch

    data = graph_data(_graph(n=5), k=2, max_dist=None)
    data["pos"] = data["pos"].double()  # made float32 by both paths
    if modality_mask:
        data["vl_mask"] = torch.tensor([True, False, True, True, False])
    fast = batch_graphs([data])
    kept = Data(
        edge_index=data["edge_index"],
        **{k: data[k].float() for k in ("pos", "vl", "text", "size")},
        **({"vl_mask": data["vl_mask"]} if modality_mask else {}),
    )
    ref = Batch.from_data_list([kept])
    assert sorted(fast.keys()) == sorted(ref.keys())
    for key in ref.keys():
        assert fast[key].dtype == ref[key].dtype, key
        assert torch.equal(fast[key], ref[key]), key
    assert data["pos"].dtype == torch.float64  # the input is not changed


def test_graph_pair_round_trip_and_split():
    g0, g1 = _graph(4, seed=1), _graph(7, seed=2)
    m = torch.tensor([3, -1, 0, 0])
    pair = to_graph_pair(g0, g1, m)
    dense = dense_batch(collate([pair, pair]))
    assert dense["pos0"].shape == (2, 4, 3) and dense["vl1"].shape == (2, 7, 16)
    assert dense["matches0"][1].tolist() == m.tolist()
    h0, h1, m2 = graphs_from_pair(pair)
    torch.testing.assert_close(h0.pos, g0.pos.float())
    torch.testing.assert_close(h1.text, g1.text.float())
    assert torch.equal(m2, m)
    d0, d1, m3 = split_pair(pair)
    assert d0.x.shape == (4, 24) and d1.x.shape == (7, 24)
    assert torch.equal(d1.edge_index, pair.edge_index1) and torch.equal(m3, m)
    with pytest.raises(DataError, match="matches"):
        to_graph_pair(g0, g1, torch.tensor([0]))


def test_rebuilt_edges_equal_pairs_built_with_those_edges():
    g0, g1, g2 = _graph(5, seed=3), _graph(9, seed=4), _graph(6, seed=5)
    m = torch.tensor([1, -1, 0, 2, -1])
    pairs = [(g0, g1, m), (g2, g0, torch.tensor([0, 1, -1, 2, 3, 4]))]
    built = collate([to_graph_pair(a, b, mm, k=4, max_dist=3.0) for a, b, mm in pairs])
    want = collate([to_graph_pair(a, b, mm, k=2, max_dist=1.5) for a, b, mm in pairs])
    got = rebuild_edges(built, k=2, max_dist=1.5)
    for side in ("0", "1"):
        e = f"edge_index{side}"
        assert torch.equal(got[e], want[e]), e
        assert not torch.equal(built[e], want[e])  # the test changes something
        assert torch.equal(got[f"pos{side}"], built[f"pos{side}"])


def test_spark_dsg_missing_gives_a_clear_import_error(without_spark_dsg, tmp_path):
    with pytest.raises(ImportError, match="pip install spark-dsg"):
        to_spark_dsg(_graph())
    other = tmp_path / "dsg.json"  # a Spark-DSG JSON is read without spark-dsg
    other.write_text('{"nodes": [], "edges": []}')
    assert read_scene_graph(other).num_nodes == 0
    binary = tmp_path / "dsg.sparkdsg"  # a binary one needs it
    binary.write_bytes(b"SPARK_DSG\x00\x01")
    with pytest.raises(DataError, match="spark-dsg") as e:
        read_scene_graph(binary)
    assert str(binary) in str(e.value)


def test_read_scene_graph_reads_topology_maps(real_topology_map):
    """The suffix dispatch reads a topology map as the topology-map reader does,
    and both agree with the file's own JSON (ids, names, centres, features)."""
    g = read_scene_graph(real_topology_map)
    ref = read_topology_map(real_topology_map)
    assert g.ids == ref.ids and g.names == ref.names
    for f in ("pos", "size", "vl", "text"):
        assert torch.equal(getattr(g, f), getattr(ref, f)), f
    nodes = json.loads(real_topology_map.read_text())["object_nodes"]["nodes"]
    assert g.num_nodes == len(nodes) == 48 and g.vl.shape == (48, 256)
    by_id = {str(n["id"]): n for n in nodes.values()}
    for i, node_id in enumerate(g.ids):
        n = by_id[node_id]
        assert g.names[i] == n["name"]
        want = torch.tensor(n["position"], dtype=torch.float64)
        torch.testing.assert_close(g.pos[i].double(), want, rtol=0, atol=1e-6)
        want = torch.tensor(n["visual_embedding"], dtype=torch.float64)
        torch.testing.assert_close(g.vl[i].double(), want, rtol=0, atol=1e-6)
