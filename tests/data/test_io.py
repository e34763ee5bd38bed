"""File formats: real topology map round trip, safe pickles, bad input."""

from __future__ import annotations

import copy
import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from sga.data import DataError
from sga.data.durable import atomic_write
from sga.data.io import (
    check_sample,
    load_scannet_sg_pickle,
    read_topology_map,
    write_json,
    write_topology_map,
)


def test_real_topology_map_loads(real_topology_map: Path):
    g = read_topology_map(real_topology_map)
    assert g.num_nodes == 48
    assert g.vl.shape == (48, 256)
    assert g.text.shape == (48, 768)
    assert g.edge_index.shape == (2, 335)
    assert "window" in g.names


def test_real_topology_map_round_trips_exactly(real_topology_map: Path, tmp_path):
    g = read_topology_map(real_topology_map)
    out = tmp_path / "copy.json"
    write_topology_map(g, out)
    assert out.read_bytes() == real_topology_map.read_bytes()


def test_written_graph_without_edge_attrs_reads_back(real_topology_map, tmp_path):
    g = read_topology_map(real_topology_map).subgraph(range(10))
    g.knn_edges(k=3)
    write_topology_map(g, tmp_path / "g.json")
    back = read_topology_map(tmp_path / "g.json")
    assert back.ids == g.ids and np.allclose(back.pos, g.pos)
    und = {tuple(sorted(e)) for e in g.edge_index.t().tolist()}
    assert back.edge_index.shape[1] == len(und)


def _corrupt(src: Path, dst: Path, fn) -> Path:
    doc = json.loads(src.read_text())
    fn(doc)
    dst.write_text(json.dumps(doc))
    return dst


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda d: d["object_nodes"]["nodes"]["1"].pop("position"), "position"),
        (
            lambda d: d["object_nodes"]["nodes"]["1"].__setitem__("position", [1, 2]),
            "position",
        ),
        (
            lambda d: d["object_nodes"]["nodes"]["1"]["visual_embedding"].pop(),
            "visual_embedding",
        ),
        (
            lambda d: next(
                iter(d["edge_hypotheses"]["default_hypothesis"]["edges"].values())
            ).__setitem__("source_id", "nope"),
            "source_id",
        ),
        (lambda d: d.pop("object_nodes"), "object_nodes"),
    ],
)
def test_bad_topology_maps_name_file_and_field(
    real_topology_map, tmp_path, edit, field
):
    bad = _corrupt(real_topology_map, tmp_path / "bad.json", edit)
    with pytest.raises(DataError, match=field) as e:
        read_topology_map(bad)
    assert str(bad) in str(e.value)


def test_nan_in_topology_map_is_refused(real_topology_map, tmp_path):
    text = real_topology_map.read_text().replace("4.4316229820251465", "NaN", 1)
    bad = tmp_path / "nan.json"
    bad.write_text(text)
    with pytest.raises(DataError, match="NaN"):
        read_topology_map(bad)


def test_released_pickles_load_under_numpy2(pkl_example: Path):
    for p in sorted((pkl_example / "pkl").glob("*.pkl")):
        assert b"numpy.core.multiarray" in p.read_bytes()  # pickled under numpy 1.x
        samples = load_scannet_sg_pickle(p)
        assert samples and isinstance(samples[0]["keypoints0"], np.ndarray)
        for i, s in enumerate(samples):
            arr = check_sample(s, p, i)
            assert arr["descriptors0"].shape[1] == 256
            assert arr["text_embedding1"].shape[1] == 384


class _Evil:
    def __reduce__(self):
        import os

        return (os.system, ("echo pwned",))


@pytest.mark.parametrize("payload", [[{"a": _Evil()}], _Evil(), [{"x": Path("/etc")}]])
def test_malicious_pickles_are_refused(tmp_path, payload):
    p = tmp_path / "evil.pkl"
    p.write_bytes(pickle.dumps(payload))
    with pytest.raises(DataError, match="refusing") as e:
        load_scannet_sg_pickle(p)
    assert str(p) in str(e.value)


def test_truncated_pickle_is_a_data_error(pkl_example, tmp_path):
    src = next((pkl_example / "pkl").glob("*.pkl"))
    p = tmp_path / "cut.pkl"
    p.write_bytes(src.read_bytes()[:1000])
    with pytest.raises(DataError, match=str(p)):
        load_scannet_sg_pickle(p)


@pytest.fixture
def sample(pkl_example):
    p = pkl_example / "pkl" / "data_list_self_matching_0_0.pkl"
    return load_scannet_sg_pickle(p)[0]


@pytest.mark.parametrize(
    ("edit", "field", "msg"),
    [
        (lambda s: s.pop("descriptors1"), "descriptors1", "missing"),
        (
            lambda s: s.__setitem__("keypoints0", s["keypoints0"][:, :2]),
            "keypoints0",
            "shape",
        ),
        (
            lambda s: s.__setitem__("descriptors1", s["descriptors1"][:, :100]),
            "descriptors0",
            "dimension",
        ),
        (
            lambda s: s["text_embedding0"].__setitem__((0, 0), np.nan),
            "text_embedding0",
            "NaN",
        ),
        (
            lambda s: s.__setitem__("matches0", s["matches0"] + 1000),
            "matches0",
            "outside graph 1",
        ),
        (
            lambda s: s.__setitem__("matches0", s["matches0"][:-1]),
            "matches0",
            "entries",
        ),
        (
            lambda s: [
                s.__setitem__(k + "0", s[k + "0"][:0])
                for k in ("keypoints", "descriptors", "text_embedding", "bbox")
            ],
            "keypoints0",
            "no nodes",
        ),
        (lambda s: s.__setitem__("bbox1", s["bbox1"][:-1]), "bbox1", "rows"),
    ],
)
def test_bad_samples_raise_data_error(sample, edit, field, msg):
    s = copy.deepcopy(sample)
    edit(s)
    with pytest.raises(DataError, match=msg) as e:
        check_sample(s, "file.pkl", 3)
    text = str(e.value)
    assert "file.pkl" in text and "sample 3" in text and field in text


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.json"
    with pytest.raises(RuntimeError):
        with atomic_write(target, "w") as f:
            f.write("partial")
            raise RuntimeError("interrupted")
    assert list(tmp_path.iterdir()) == []


def test_write_json_is_strict_json(tmp_path):
    doc = {"a": float("nan"), "b": [np.float32(0.5), np.int64(3)], "c": np.ones(2)}
    back = write_json(tmp_path / "r.json", doc)
    text = (tmp_path / "r.json").read_text()
    assert "NaN" not in text
    assert json.loads(text) == back == {"a": None, "b": [0.5, 3], "c": [1.0, 1.0]}
