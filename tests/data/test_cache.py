"""Pair cache and DataModule: offsets, many-to-one, resume, loaders."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import torch

from sga.data import DataError
from sga.data.cache import PairCache, build_cache
from sga.data.datamodule import ScanNetSGDataModule, discover
from sga.data.pair import collate, dense_batch, flat_matches0, pair_count


def _reference_pairs(srcs, scale: float) -> list:
    """GraphPairs built straight from the pickles (independent of the cache):
    positions and boxes times the scene scale, kNN edges by the scene-graph code."""
    from sga.data.io import check_sample
    from sga.data.pair import to_graph_pair
    from sga.data.scene_graph import SceneGraph

    pairs = []
    for src in srcs:
        for i, s in enumerate(pickle.loads(src.path.read_bytes())):
            a = check_sample(s, src.path, i)
            g = [
                SceneGraph(
                    ids=[str(j) for j in range(len(a[f"keypoints{side}"]))],
                    names=[""] * len(a[f"keypoints{side}"]),
                    pos=a[f"keypoints{side}"].astype(np.float64) * scale,
                    vl=a[f"descriptors{side}"],
                    text=a[f"text_embedding{side}"],
                    size=a[f"bbox{side}"].astype(np.float64) * scale,
                )
                for side in "01"
            ]
            pairs.append(to_graph_pair(g[0], g[1], a["matches0"]))
    return pairs


def test_batch_equals_collate_of_pairs_built_from_the_pickles(fake_root, tmp_path):
    srcs = discover(fake_root)["training"]
    cache = PairCache(build_cache(srcs, tmp_path / "c", scale=10.0, progress=False))
    assert len(cache) == 60
    idx = [5, 44, 0, 21, 59, 5]
    fast = cache.batch(idx)
    pairs = _reference_pairs(srcs, 10.0)
    ref = collate([pairs[i] for i in idx])
    for key in (
        "pos0",
        "pos1",
        "vl0",
        "vl1",
        "text0",
        "size1",
        "edge_index0",
        "edge_index1",
        "matches0",
        "pos0_batch",
        "pos1_batch",
        "pos0_ptr",
    ):
        tol = 2e-2 if key.startswith(("vl", "text")) else 1e-5  # float16 features
        assert torch.allclose(fast[key].float(), ref[key].float(), atol=tol), key
    assert fast.group == ["cross", "subscan", "cross", "self", "subscan", "cross"]
    assert pair_count(fast) == 6
    # edges never cross pairs, and stay inside each graph's node range
    src, dst = fast.edge_index1
    assert torch.equal(fast.pos1_batch[src], fast.pos1_batch[dst])


def test_values_and_scale_follow_the_pickles(fake_root, tmp_path):
    srcs = discover(fake_root)["training"]
    cache = PairCache(build_cache(srcs, tmp_path / "c", scale=10.0, progress=False))
    raw = pickle.loads(srcs[0].path.read_bytes())
    for i in (0, 7):
        g = cache.get(i)
        assert np.allclose(g.pos0.numpy(), raw[i]["keypoints0"] * 10.0, atol=1e-5)
        assert np.allclose(g.size1.numpy(), raw[i]["bbox1"] * 10.0, atol=1e-5)
        assert np.allclose(g.vl0.numpy(), raw[i]["descriptors0"], atol=2e-2)
        assert np.array_equal(g.matches0.numpy(), raw[i]["matches0"])
    # the shared scan graph is stored once
    assert cache.shards[0].info["graphs"] == 21


def test_many_to_one_survives_batching_with_offsets(fake_root, tmp_path):
    cache = PairCache(
        build_cache(
            discover(fake_root)["training"], tmp_path / "c", scale=1.0, progress=False
        )
    )
    b = cache.batch([3, 4])
    d = dense_batch(b)
    for row in range(2):
        m = d["matches0"][row]
        assert m[0] == m[1] == 0  # two frame nodes -> scan node 0
    flat = flat_matches0(b)
    n1_first = int(b.pos1_ptr[1])
    second = flat[b.pos0_batch == 1]
    assert second[0] == second[1] == n1_first
    assert (flat[b.matches0 < 0] == -1).all()


def test_conversion_resumes_after_interruption(fake_root, tmp_path, monkeypatch):
    import sga.data.cache.folders as folders_mod

    srcs = discover(fake_root)["training"]
    real = folders_mod.convert_file
    calls = []

    def flaky(src, d, *a, **kw):
        calls.append(src.path.name)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(src, d, *a, **kw)

    monkeypatch.setattr(folders_mod, "convert_file", flaky)
    with pytest.raises(KeyboardInterrupt):
        build_cache(srcs, tmp_path / "c", scale=1.0, progress=False)
    done = [p for p in (tmp_path / "c").iterdir() if p.is_dir()]
    assert len(done) == 1 and not done[0].name.endswith(".tmp")
    monkeypatch.setattr(folders_mod, "convert_file", real)
    calls.clear()
    monkeypatch.setattr(
        folders_mod,
        "convert_file",
        lambda src, d, *a, **kw: (calls.append(src.path.name), real(src, d, *a, **kw)),
    )
    dirs = build_cache(srcs, tmp_path / "c", scale=1.0, progress=False)
    assert len(calls) == 2 and len(PairCache(dirs)) == 60


def test_bad_pickle_fails_at_conversion_naming_sample(fake_root, tmp_path):
    p = fake_root / "pkl" / "training" / "data_list_self_matching_0_0.pkl"
    samples = pickle.loads(p.read_bytes())
    samples[4]["matches0"] = samples[4]["matches0"] + 99
    p.write_bytes(pickle.dumps(samples))
    with pytest.raises(DataError, match=r"sample 4.*matches0"):
        build_cache(
            discover(fake_root)["training"], tmp_path / "c", 1.0, progress=False
        )
    assert not any(
        d.name.endswith(".tmp") and d.exists()
        for d in (tmp_path / "c").iterdir()
        if "self" in d.name
    )


def test_datamodule_reads_released_layout(fake_root, tmp_path):
    dm = ScanNetSGDataModule(
        root=str(fake_root),
        batch_size=8,
        vl_dim=16,
        text_dim=8,
        cache_dir=str(tmp_path / "cache"),
    )
    dm.prepare_data()
    dm.setup("fit")
    assert dm.group_names("validation") == ["self", "cross"]
    assert dm.group_names("test") == ["self", "cross"]
    batch = next(iter(dm.train_dataloader()))
    assert pair_count(batch) == 8 and set(batch.group) <= {"self", "cross"}
    assert sum(len(loader.dataset) for loader in dm.val_dataloader()) == 40
    s2s = ScanNetSGDataModule(
        root=str(fake_root),
        task="s2s",
        batch_size=4,
        vl_dim=16,
        text_dim=8,
        cache_dir=str(tmp_path / "cache"),
    )
    s2s.setup("test")
    assert s2s.group_names("test") == ["subscan"]
    b = next(iter(s2s.test_dataloader()[0]))
    assert torch.isfinite(b.overlap_ratio).all()


def test_f2s_and_s2s_never_train_on_open_vocabulary_files(fake_root, tmp_path):
    import shutil

    for split in ("training", "test"):
        ov = fake_root / "pkl_open_vocab" / split
        ov.mkdir(parents=True)
        shutil.copy(fake_root / "pkl" / split / "data_list_self_matching_0_0.pkl", ov)
    sizes = {}
    for task in ("f2s", "s2s", "all"):
        dm = ScanNetSGDataModule(
            root=str(fake_root), task=task, vl_dim=16, text_dim=8,
            cache_dir=str(tmp_path / "cache"),
        )  # fmt: skip
        dm.prepare_data()
        dm.setup("fit")
        sizes[task] = len(dm.datasets["training"][0])
        groups = set(dm.datasets["training"][0].cache.batch(range(sizes[task])).group)
        assert ("open_vocab" in groups) == (task == "all"), task
    # the released pickles: 20 pairs per file; f2s = self + cross, s2s = subscan
    assert (sizes["f2s"], sizes["s2s"], sizes["all"]) == (40, 20, 80)
    # evaluation still reports the open-vocabulary group
    assert "open_vocab" in dm.group_names("test")


def test_datamodule_rejects_wrong_feature_dims(fake_root, tmp_path):
    dm = ScanNetSGDataModule(root=str(fake_root), cache_dir=str(tmp_path / "c"))
    with pytest.raises(DataError, match="vl_dim=16"):
        dm.setup("fit")


def test_shared_example_layout_discovers(pkl_example, tmp_path):
    srcs = discover(pkl_example)
    groups = sorted(s.group for v in srcs.values() for s in v)
    assert groups == ["self", "subscan"]
    dirs = build_cache(
        [s for v in srcs.values() for s in v], tmp_path / "c", 1.0, progress=False
    )
    assert len(PairCache(dirs)) == 9


@pytest.mark.slow  # 17 s on two cores: generates the tiny set twice
def test_datamodule_regenerates_a_stale_synthetic_set(tmp_path):
    """A cached synthetic set from another generator version is not reused."""
    dm = ScanNetSGDataModule(cache_dir=str(tmp_path / "c"), synth_preset="tiny")
    dm.prepare_data()
    marker = dm.data_root / "meta_data" / "generator.json"
    current = json.loads(marker.read_text())
    stale = {**current, "version": current["version"] - 1}
    marker.write_text(json.dumps(stale))
    dm.prepare_data()
    assert json.loads(marker.read_text()) == current


def test_a_shard_keeps_only_its_feature_arrays_mapped(fake_root, tmp_path):
    """One open file per memory-mapped array: only vl stays mapped (text is a
    small table), so a 700-shard set opens within a thousand files."""
    from sga.data.cache import MAPPED_ARRAYS

    srcs = discover(fake_root)["training"]
    cache = PairCache(build_cache(srcs, tmp_path / "c", scale=10.0, progress=False))
    shard = cache.shards[0]
    for name, a in shard.nodes.items():
        assert isinstance(a, np.memmap) == (name in MAPPED_ARRAYS), name
    for a in (shard.edges, shard.matches, shard.graph_ptr, shard.g0, shard.overlap):
        assert not isinstance(a, np.memmap)


def test_open_file_limit_is_raised_up_to_the_hard_limit(monkeypatch):
    import resource

    import sga.data.cache as cache_mod
    import sga.data.cache.arrays as format_mod

    calls = []
    monkeypatch.setattr(format_mod, "_open_files", lambda: 10)
    monkeypatch.setattr(resource, "setrlimit", lambda k, v: calls.append(v))
    monkeypatch.setattr(resource, "getrlimit", lambda k: (1024, 4096))
    cache_mod.ensure_open_files(500, "here")  # 10 + 500 + reserve fits in 1024
    assert calls == []
    cache_mod.ensure_open_files(1400, "here")  # raised to what is needed
    assert calls == [(10 + 1400 + cache_mod.OPEN_FILES_RESERVE, 4096)]
    with pytest.raises(DataError, match="hard limit is 4096") as e:
        cache_mod.ensure_open_files(5000, "shards/training")
    assert "shards/training" in str(e.value)


def test_running_out_of_open_files_says_so(fake_root, tmp_path, monkeypatch):
    import errno

    import sga.data.cache.shard as shard_mod

    dirs = build_cache(discover(fake_root)["training"], tmp_path / "c", 10.0, False)

    def full(*a, **k):
        raise OSError(errno.EMFILE, "Too many open files")

    monkeypatch.setattr(shard_mod, "read_npy", full)
    with pytest.raises(DataError, match="too many open files.*ulimit -n"):
        PairCache(dirs)
