"""The native cache is a file format too: a crafted or damaged shard fails when
it is opened, with a DataError naming the file, never mid-epoch."""

from __future__ import annotations

import json
import pickle
import shutil

import numpy as np
import pytest

from sga.data.cache import Shard, SourceFile, convert_file
from sga.data.errors import DataError


@pytest.fixture(scope="module")
def shard(tmp_path_factory):
    d = tmp_path_factory.mktemp("shard")
    rng = np.random.default_rng(0)
    samples = []
    for _ in range(5):
        s = {"matches0": np.array([0, 2, -1, 1])}
        for side, n in (("0", 4), ("1", 6)):
            s[f"keypoints{side}"] = rng.random((n, 3))
            s[f"descriptors{side}"] = rng.random((n, 8))
            s[f"text_embedding{side}"] = rng.random((n, 4)).astype(np.float32)
            s[f"bbox{side}"] = rng.random((n, 3))
        samples.append(s)
    src = d / "data_list_self_matching_0_0.pkl"
    src.write_bytes(pickle.dumps(samples))
    convert_file(SourceFile(src, "f2s", "self"), d / "good", 1.0, 4, 3.0)
    return d / "good"


def _edit(name: str, fn):  # noqa: ANN001
    def apply(folder):  # noqa: ANN001
        path = folder / f"{name}.npy"
        np.save(path, fn(np.load(path)), allow_pickle=True)

    return apply


def _truncate(folder):  # noqa: ANN001
    raw = (folder / "vl.npy").read_bytes()
    (folder / "vl.npy").write_bytes(raw[: len(raw) // 2])


def _info(edit):  # noqa: ANN001
    def apply(folder):  # noqa: ANN001
        info = json.loads((folder / "info.json").read_text())
        edit(info)
        (folder / "info.json").write_text(json.dumps(info))

    return apply


def _nan(a):  # noqa: ANN001
    a = a.copy()
    a[0, 0] = np.nan
    return a


CORRUPTIONS = {
    "edge outside its graph": (_edit("edges", lambda a: a + 100), "edges"),
    "negative edge": (_edit("edges", lambda a: a - 100), "edges"),
    "match outside graph 1": (_edit("matches", lambda a: a + 50), "matches"),
    "graph index outside": (_edit("g1", lambda a: a + 50), "g1"),
    "decreasing pointer": (_edit("graph_ptr", lambda a: a[::-1].copy()), "graph_ptr"),
    "object dtype": (_edit("overlap", lambda a: a.astype(object)), "overlap"),
    "float matches": (_edit("matches", lambda a: a.astype(float)), "matches"),
    "NaN feature": (_edit("vl", _nan), "vl"),
    "wrong width": (_edit("text_table", lambda a: a[:, :2].copy()), "text_table"),
    "NaN text": (_edit("text_table", _nan), "text_table"),
    "text row outside the table": (_edit("text_index", lambda a: a + 99), "text_index"),
    "negative text row": (_edit("text_index", lambda a: a - 99), "text_index"),
    "text index miscounted": (
        _edit("text_index", lambda a: a[1:].copy()),
        "text_index",
    ),
    "truncated array": (_truncate, "vl"),
    "pairs miscounted": (_info(lambda i: i.update(pairs=99)), "info.json"),
    "count of the wrong type": (_info(lambda i: i.update(graphs="2")), "info.json"),
}


def test_the_good_shard_opens(shard):
    assert len(Shard(shard)) == 5


def test_a_crafted_compact_index_is_a_data_error(shard, tmp_path):
    """A dataset stored as shards names them in `shards/index.json`: names that
    leave `shards/<split>/`, unknown groups and bad params are refused."""
    from sga.data.cache import COMPACT_INDEX, read_compact_index

    params = {"scale": 10.0, "k": 4, "max_dist": 3.0}
    good = {"format": "sga-shards", "version": 2, "params": params}
    cases = {
        "params": {**good, "params": {**params, "k": "4"}},
        "format": {**good, "format": "other"},
        "version": {**good, "version": 1},
        "shards.training[0]": {
            **good,
            "shards": {"training": [["../x", "f2s", "self"]]},
        },
        "shards.test[0]": {**good, "shards": {"test": [["s", "f2s", "subscan"]]}},
        "shards": {**good, "shards": {"elsewhere": []}},
    }
    for field, doc in cases.items():
        index = tmp_path / COMPACT_INDEX
        index.parent.mkdir(parents=True, exist_ok=True)
        index.write_text(json.dumps({"shards": {}, **doc}))
        with pytest.raises(DataError) as e:
            read_compact_index(tmp_path)
        assert e.value.field == field and "index.json" in e.value.path, field


@pytest.mark.parametrize("name", sorted(CORRUPTIONS))
def test_a_corrupt_shard_is_a_data_error_naming_the_file(shard, tmp_path, name):
    corrupt, file = CORRUPTIONS[name]
    folder = tmp_path / "s"
    shutil.copytree(shard, folder)
    corrupt(folder)
    with pytest.raises(DataError) as e:
        Shard(folder)
    assert file in (e.value.path or ""), str(e.value)
