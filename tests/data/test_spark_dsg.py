"""Spark-DSG for real: graphs built with the spark_dsg API, round trips through
its file formats, and `sga.align` on a Spark-DSG file."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import torch

from sga.align import main as align_main
from sga.data.errors import DataError, DataWarning
from sga.data.io import (
    from_spark_dsg,
    read_scene_graph,
    read_topology_map,
    to_spark_dsg,
    write_scene_graph,
)

dsg = pytest.importorskip(
    "spark_dsg", reason="spark-dsg has no wheel for this platform (optional extra)"
)


def hydra_like_graph():
    """Objects as a Hydra user makes them: semantic labels, boxes, features."""
    G = dsg.DynamicSceneGraph()
    rng = np.random.default_rng(0)
    for i in range(4):
        a = dsg.ObjectNodeAttributes()
        a.semantic_label = 3 + i
        a.name = ["chair", "table", "", "lamp"][i]
        a.position = np.array([i, 2.0 * i, 0.5])
        a.bounding_box = dsg.BoundingBox(
            np.array([0.5, 0.4, 0.9 + i], np.float32),
            np.array([i, 2.0 * i, 0.5], np.float32),
        )
        a.semantic_feature = rng.normal(size=(6, 1))
        G.add_node(dsg.DsgLayers.OBJECTS, dsg.NodeSymbol("O", 10 + i).value, a)
    G.insert_edge(dsg.NodeSymbol("O", 10).value, dsg.NodeSymbol("O", 11).value)
    G.insert_edge(dsg.NodeSymbol("O", 12).value, dsg.NodeSymbol("O", 13).value)
    return G


def test_a_graph_built_with_the_spark_dsg_api_reads_as_a_scene_graph():
    with pytest.warns(DataWarning, match="1 of 4 nodes"):
        g = from_spark_dsg(hydra_like_graph())
    assert g.num_nodes == 4
    assert g.names == ["chair", "table", "label 5", "lamp"]  # no name: the label
    assert g.meta["semantic_labels"] == [3, 4, 5, 6]
    assert torch.allclose(g.pos[2].double(), torch.tensor([2.0, 4.0, 0.5]).double())
    assert torch.allclose(g.size[3].double(), torch.tensor([0.5, 0.4, 3.9]).double())
    assert g.vl.shape == (4, 6) and g.text is None
    edges = {tuple(e) for e in g.edge_index.t().tolist()}
    assert edges == {(0, 1), (1, 0), (2, 3), (3, 2)}  # undirected: both ways


def test_real_topology_map_round_trips_through_spark_dsg(real_topology_map):
    g = read_topology_map(real_topology_map)
    h = from_spark_dsg(to_spark_dsg(g))
    assert h.ids == g.ids and h.names == g.names
    for f in ("pos", "size", "vl", "text"):
        torch.testing.assert_close(
            getattr(h, f).double(), getattr(g, f).double(), atol=1e-6, rtol=0
        )
    undirected = {frozenset(e) for e in g.edge_index.t().tolist() if e[0] != e[1]}
    assert {frozenset(e) for e in h.edge_index.t().tolist()} == undirected


@pytest.mark.parametrize("suffix", [".sparkdsg", ".bson", ".dsg.json"])
def test_spark_dsg_files_round_trip(real_topology_map, tmp_path, suffix):
    g = read_topology_map(real_topology_map)
    path = tmp_path / f"g{suffix}"
    write_scene_graph(g, path)
    h = read_scene_graph(path)
    assert h.ids == g.ids and h.meta["source"] == str(path)
    torch.testing.assert_close(h.vl.double(), g.vl.double(), atol=1e-6, rtol=0)


def test_bad_spark_dsg_files_are_data_errors(tmp_path):
    bad = tmp_path / "bad.sparkdsg"
    bad.write_bytes(b"\x00\x01 not a scene graph")
    with pytest.raises(DataError) as e:
        read_scene_graph(bad)
    assert str(bad) in str(e.value)
    with pytest.raises(DataError, match="No such file"):
        read_scene_graph(tmp_path / "missing.sparkdsg")
    with pytest.raises(ValueError, match="sparkdsg"):
        with pytest.warns(DataWarning):
            write_scene_graph(from_spark_dsg(hydra_like_graph()), tmp_path / "g.dsg")


def test_align_reads_a_spark_dsg_file_end_to_end(real_topology_map, tmp_path):
    g = read_topology_map(real_topology_map)
    # graph A: the map moved by a known rigid motion, saved as Spark-DSG
    c, s = np.cos(0.7), np.sin(0.7)
    R = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=g.pos.dtype)
    g.pos = g.pos @ R.T + torch.tensor([1.0, -2.0, 0.3], dtype=g.pos.dtype)
    a = tmp_path / "a.sparkdsg"
    write_scene_graph(g, a)
    out = tmp_path / "r.json"
    argv = [str(a), str(real_topology_map), "--zero-shot", "--out", str(out)]
    assert align_main(argv) == 0
    doc = json.loads(out.read_text())
    correct = sum(m["id_a"] == m["id_b"] for m in doc["matches"])
    assert correct >= 0.9 * g.num_nodes


def test_spark_dsg_warnings_never_reach_stdout(hydra, capfd):
    """spark-dsg's C++ warns about an old encoding on stdout, where sga.align and
    sga.relocalize write their JSON: it is sent to stderr while it loads."""
    from sga.data.io import read_scene_graph

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataWarning)
        g = read_scene_graph(hydra / "apartment_dsg.json")
    out, err = capfd.readouterr()
    assert g.num_nodes == 7
    assert out == "" and "outdated encoding" in err
