"""The scenes' graphs kept in a scene index: a disk round trip equal to the graphs
added, older indexes without them, and crafted graph files refused by name."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from sga.data.errors import DataError
from sga.data.scene_graph import UPRIGHT, SceneGraph
from sga.index import Database, SceneIndex

ENCODER = "0123456789abcdef"


def scenes(t: int, seed: int = 0) -> list[SceneGraph]:
    """`t` graphs of 1-5 nodes with 6-d text and 8-d visual features."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(t):
        n = int(rng.integers(1, 6))
        out.append(
            SceneGraph(
                ids=[f"n{k}_{i}" for i in range(n)],
                names=[f"label{i % 3}" for i in range(n)],
                pos=rng.uniform(-3, 3, (n, 3)),
                vl=rng.standard_normal((n, 8)),
                text=rng.standard_normal((n, 6)),
                size=rng.uniform(0.1, 2, (n, 3)),
                meta={UPRIGHT: bool(k % 2)},
            )
        )
    return out


def database(graphs: list[SceneGraph]) -> Database:
    """The graphs' nodes as a Database (descriptors: their text)."""
    n = max(g.num_nodes for g in graphs)
    mask = torch.zeros(len(graphs), n, dtype=torch.bool)
    pos, desc = torch.zeros(len(graphs), n, 3), torch.zeros(len(graphs), n, 6)
    for k, g in enumerate(graphs):
        mask[k, : g.num_nodes] = True
        pos[k, : g.num_nodes] = g.pos.float()
        desc[k, : g.num_nodes] = g.text.float()
    return Database(pos=pos, desc=desc, mask=mask, cls=None)


def index_with(graphs: list[SceneGraph], chunks: int = 2) -> SceneIndex:
    idx = SceneIndex(4, 6, encoder=ENCODER)
    cls = np.random.default_rng(1).standard_normal((len(graphs), 4))
    for part in np.array_split(np.arange(len(graphs)), chunks):
        got = [graphs[i] for i in part]
        idx.add(cls[part], [f"s{i}" for i in part], database(got), got)
    return idx


def test_the_graphs_round_trip_through_disk(tmp_path):
    graphs = scenes(9)
    idx = index_with(graphs, chunks=3)  # three segments
    assert idx.graph_widths == (6, 8)
    idx.save(tmp_path / "ix")
    loaded = SceneIndex.load(tmp_path / "ix")
    assert loaded.graph_widths == (6, 8) and len(loaded.segments) == 3
    for k, want in enumerate(graphs):
        got = loaded.scene_graph(k)
        assert got.ids == want.ids and got.names == want.names
        assert got.meta == {"source": f"s{k}", UPRIGHT: want.meta[UPRIGHT]}
        torch.testing.assert_close(got.pos, want.pos.float())
        torch.testing.assert_close(got.size, want.size.float())
        for key in ("text", "vl"):  # float16 on disk
            torch.testing.assert_close(
                getattr(got, key), getattr(want, key).float(), atol=2e-3, rtol=1e-3
            )
        assert got.edge_index is None
    # extending with graphs of other widths, or without graphs, is refused
    with pytest.raises(ValueError, match="pass graphs"):
        loaded.add(np.ones((1, 4)), ["x"], database(graphs[:1]))
    narrow = [dataclasses.replace(graphs[0], vl=None)]
    with pytest.raises(ValueError, match="widths"):
        loaded.add(np.ones((1, 4)), ["x"], database(graphs[:1]), narrow)
    with pytest.raises(ValueError, match="scenes encoded in db"):
        loaded.add(np.ones((1, 4)), ["x"], database(graphs[:1]), graphs[1:2])


def test_an_index_without_graphs_loads_and_says_so(tmp_path):
    idx = SceneIndex(4, 6, encoder=ENCODER)
    idx.add(np.ones((2, 4)), ["a", "b"], database(scenes(2)))
    idx.save(tmp_path / "ix")
    meta = json.loads((tmp_path / "ix" / "index.json").read_text())
    del meta["graphs"]  # as sga wrote it before graphs were kept
    (tmp_path / "ix" / "index.json").write_text(json.dumps(meta))
    loaded = SceneIndex.load(tmp_path / "ix")
    assert loaded.graph_widths is None
    with pytest.raises(ValueError, match="keeps no scene graphs"):
        loaded.scene_graph(0)
    with pytest.raises(ValueError, match="keeps no graphs of its first scenes"):
        loaded.add(np.ones((1, 4)), ["c"], database(scenes(1)), scenes(1))
    with pytest.raises(DataError, match="before scene graphs were kept") as e:
        loaded.extend(index_with(scenes(2), chunks=1))  # sga.index build --add
    assert e.value.field == "graphs" and "--overwrite" in str(e.value)


@pytest.fixture
def saved(tmp_path):
    return index_with(scenes(6), chunks=1).save(tmp_path / "ix")


def _nodes(folder, edit):
    path = folder / "seg-00000" / "nodes.json"
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))


@pytest.mark.parametrize(
    "edit,match,where,field",
    [
        (lambda d: _nodes(d, lambda x: x["ids"].pop()), "list of", "nodes.json", "ids"),
        (
            lambda d: _nodes(d, lambda x: x["labels"].__setitem__(0, 3)),
            "list of",
            "nodes.json",
            "labels",
        ),
        (
            lambda d: _nodes(d, lambda x: x["upright"].__setitem__(0, "yes")),
            "list of 6 bools",
            "nodes.json",
            "upright",
        ),
        (
            lambda d: _nodes(d, lambda x: x["ids"].__setitem__(1, x["ids"][0])),
            "repeated node ids",
            "nodes.json",
            "ids",
        ),
        (
            lambda d: np.save(
                d / "seg-00000" / "text.npy", np.zeros((2, 6), np.float16)
            ),
            "expected float16",
            "text.npy",
            None,
        ),
        (
            lambda d: (d / "index.json").write_text(
                (d / "index.json").read_text().replace('"vl_dim": 8', '"vl_dim": -8')
            ),
            "must be a width",
            "index.json",
            "vl_dim",
        ),
        (
            lambda d: (d / "seg-00000" / "size.npy").unlink(),
            "size.npy",
            "size.npy",
            None,
        ),
    ],
)
def test_crafted_graph_files_are_refused_by_name(saved, edit, match, where, field):
    edit(saved)
    with pytest.raises(DataError, match=match) as e:
        SceneIndex.load(saved)
    assert e.value.path.endswith(where)
    if field is not None:
        assert e.value.field == field


@pytest.mark.parametrize("key,value", [("text", np.inf), ("size", -1.0)])
def test_bad_rows_are_refused_when_their_scene_is_read(saved, key, value):
    path = saved / "seg-00000" / f"{key}.npy"
    a = np.load(path)
    a[0] = value
    np.save(path, a)
    idx = SceneIndex.load(saved)  # opening reads no row
    idx.scene_graph(5)  # other scenes read fine
    with pytest.raises(DataError, match=r"scene 's0' \(row 0\)") as e:
        idx.scene_graph(0)
    assert e.value.path.endswith(f"{key}.npy")
