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


def _wrapping(a):  # noqa: ANN001
    """Pointers whose differences all look positive once np.diff wraps around:
    +q, +2q, +3q on entries 1-3 (4q = 2^64 = 0)."""
    p = a.astype(np.int64).view(np.uint64).copy()
    for i in (1, 2, 3):
        p[i] += np.uint64(i * 2**62)
    assert (np.diff(p.view(np.int64)) > 0).all()  # what a diff-only check saw
    return p.view(np.int64)


CORRUPTIONS = {
    "wrapping pointer": (_edit("graph_ptr", _wrapping), "graph_ptr"),
    "unsigned pointer past int64": (
        _edit("graph_ptr", lambda a: a.astype(np.uint64) + np.uint64(2**63)),
        "graph_ptr",
    ),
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
    "frame ids not strings": (
        _info(lambda i: i.update(frame_id=[1] * i["pairs"])),
        "info.json",
    ),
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
    one = ["s", "f2s", "self"]
    (tmp_path / "shards" / "training").mkdir(parents=True)
    (tmp_path / "shards" / "test").mkdir()
    shutil.copytree(shard, tmp_path / "shards" / "training" / "s")
    (tmp_path / "shards" / "test" / "t").symlink_to("../training/s")
    cases |= {
        "version ": {**good, "version": 2.0},
        "shards.training[0] ": {**good, "shards": {"training": [["a\x00b", *one[1:]]]}},
        "shards.training[0]  ": {**good, "shards": {"training": [["nope", *one[1:]]]}},
        "shards.training[1]": {**good, "shards": {"training": [one, one]}},
        "shards.test[0] ": {
            **good,
            "shards": {"training": [one], "test": [["t", *one[1:]]]},
        },
    }
    for field, doc in cases.items():
        index = tmp_path / COMPACT_INDEX
        index.write_text(json.dumps({"shards": {}, **doc}))
        with pytest.raises(DataError) as e:
            read_compact_index(tmp_path)
        assert e.value.field == field.strip(), field
        assert "index.json" in e.value.path, field
    good["shards"] = {"training": [one]}
    index.write_text(json.dumps(good))
    assert len(read_compact_index(tmp_path)[1]["training"]) == 1
    # what the index says of a shard must be what the shard says of itself
    for field, doc in {
        "group": {**good, "shards": {"training": [["s", "f2s", "cross"]]}},
        "k": {**good, "params": {**params, "k": 8}},
        "max_dist": {**good, "params": {**params, "max_dist": None}},
    }.items():
        index.write_text(json.dumps(doc))
        with pytest.raises(DataError) as e:
            read_compact_index(tmp_path)
        assert e.value.field == field and "info.json" in e.value.path, field


def test_re_edging_copies_only_the_shards_regular_arrays(shard, tmp_path):
    """Re-edging copies a shard (when k or max_dist differ): a link to a device
    or to a file outside is never followed, a missing info.json is a DataError."""
    from sga.data.cache import reedge_cache, reedge_shard

    folder = tmp_path / "s"
    shutil.copytree(shard, folder)
    (folder / "zzz").symlink_to("/dev/zero")
    (folder / "stolen.txt").symlink_to("/etc/hostname")
    (folder / "sub").mkdir()
    reedge_shard(folder, tmp_path / "out", 6, 3.0)
    assert len(Shard(tmp_path / "out")) == 5
    assert not {"zzz", "stolen.txt", "sub"} & {
        p.name for p in (tmp_path / "out").iterdir()
    }
    (folder / "overlap.npy").rename(tmp_path / "elsewhere.npy")
    (folder / "overlap.npy").symlink_to(tmp_path / "elsewhere.npy")
    with pytest.raises(DataError, match="not a regular file|leads out of"):
        reedge_shard(folder, tmp_path / "out2", 6, 3.0)
    (folder / "info.json").unlink()
    with pytest.raises(DataError) as e:
        reedge_cache([folder], tmp_path / "cache", 6, 3.0, progress=False)
    assert "info.json" in e.value.path


@pytest.mark.parametrize("name", sorted(CORRUPTIONS))
def test_a_corrupt_shard_is_a_data_error_naming_the_file(shard, tmp_path, name):
    corrupt, file = CORRUPTIONS[name]
    folder = tmp_path / "s"
    shutil.copytree(shard, folder)
    corrupt(folder)
    with pytest.raises(DataError) as e:
        Shard(folder)
    assert file in (e.value.path or ""), str(e.value)
