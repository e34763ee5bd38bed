"""Synthetic ScanNet-SG: determinism, layout, geometry and statistics."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import numpy as np
import pytest

from sga.data.io import load_scannet_sg_pickle, read_meta_data, read_topology_map
from sga.data.pair import pair_count
from sga.data.stats import dataset_stats, find_pickles
from sga.data.synth import generate
from sga.data.synth.presets import make_config
from sga.data.synth.render import rot_z, trajectory, visibility
from sga.data.synth.room import load_vocabulary, make_room

SAMPLE_KEYS = {
    "keypoints0",
    "descriptors0",
    "bbox0",
    "text_embedding0",
    "keypoints1",
    "descriptors1",
    "text_embedding1",
    "bbox1",
    "matches0",
}


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return generate(
        tmp_path_factory.mktemp("synth") / "tiny", seed=3, preset="tiny", progress=False
    )


def test_deterministic_and_independent_of_workers(tiny: Path, tmp_path: Path):
    again = generate(tmp_path / "w2", seed=3, preset="tiny", workers=2, progress=False)
    a, b = _files(tiny), _files(again)
    assert a.keys() == b.keys()
    assert all(a[k] == b[k] for k in a)
    other = generate(tmp_path / "s4", seed=4, preset="tiny", progress=False)
    c = _files(other)
    assert any(a[k] != c.get(k) for k in a if k.endswith(".pkl"))


def test_generate_is_idempotent_and_refuses_foreign_folders(tiny: Path):
    stamp = {k: v for k, v in _files(tiny).items()}
    assert generate(tiny, seed=3, preset="tiny", progress=False) == tiny
    assert _files(tiny) == stamp
    with pytest.raises(FileExistsError):
        generate(tiny, seed=5, preset="tiny", progress=False)
    assert not list(tiny.parent.glob(".tiny.tmp-*"))  # no partial folder left over


def test_layout_keys_and_ranges(tiny: Path):
    meta = json.loads((tiny / "meta_data" / "meta_data.json").read_text())
    assert meta["feature_dim"] == 256
    R = read_meta_data(tiny)["scale"]
    assert R == pytest.approx(max(meta[a][1] - meta[a][0] for a in "xyz"))
    groups = find_pickles(tiny)
    for split in ("training", "validation", "test"):
        for kind in ("self", "cross", "subscan"):
            assert (split, kind) in groups, (split, kind)
        assert list((tiny / split / "scans").glob("scene*_0*/topology_map.json"))
    assert ("test", "open_vocab_self") in groups
    assert ("test", "open_vocab_cross") in groups
    for (_, kind), files in groups.items():
        for f in files:
            assert f.name.startswith(f"data_list_{kind.replace('open_vocab_', '')}_")
            for s in load_scannet_sg_pickle(f):
                assert SAMPLE_KEYS <= s.keys()
                for k in "01":
                    n = len(s[f"keypoints{k}"])
                    assert s[f"keypoints{k}"].dtype == np.float64
                    assert s[f"descriptors{k}"].shape == (n, 256)
                    assert s[f"text_embedding{k}"].shape == (n, 384)
                    assert s[f"text_embedding{k}"].dtype == np.float32
                    assert (
                        0 <= s[f"keypoints{k}"].min() <= s[f"keypoints{k}"].max() <= 1
                    )
                    assert (s[f"bbox{k}"] > 0).all() and (s[f"bbox{k}"] <= 1).all()
                m = s["matches0"]
                assert m.dtype == np.int64 and m.shape == (len(s["keypoints0"]),)
                assert m.min() >= -1 and m.max() < len(s["keypoints1"])
                if kind == "subscan":
                    hit = m[m >= 0]
                    assert len(np.unique(hit)) == len(hit)  # no many-to-one
                    assert 0 < s["overlap_ratio"] <= 1
                    assert isinstance(s["overlap_ratio"], float)
                    assert s["overlap_ratio"] == pytest.approx(
                        len(hit) / min(len(m), len(s["keypoints1"]))
                    )
                    assert {"subscan_id0", "subscan_id1"} <= s.keys()
                    assert s["frame_scene"] != s["scene_graph_id"]
                else:
                    assert (m >= 0).any() and len(m) >= 2
                    assert isinstance(s["frame_id"], str)
                    same = s["frame_scene"] == s["scene_graph_id"]
                    assert same == (kind.endswith("self"))


def test_scan_graphs_match_pickles_and_sbert(tiny: Path):
    from sga.data.text import embed_texts

    f = find_pickles(tiny)["training", "self"][0]
    s = load_scannet_sg_pickle(f)[0]
    g = read_topology_map(
        tiny / "training" / "scans" / s["scene_graph_id"] / "topology_map.json"
    )
    lo = read_meta_data(tiny)["x"][0]
    R = read_meta_data(tiny)["scale"]
    np.testing.assert_allclose(g.pos.numpy(), s["keypoints1"] * R + lo, atol=1e-9)
    np.testing.assert_allclose(g.vl.numpy(), s["descriptors1"], atol=1e-12)
    np.testing.assert_allclose(
        embed_texts(g.names[:3]), s["text_embedding1"][:3], atol=1e-6
    )
    assert g.edge_index is not None and g.edge_index.shape[1] > 0


def test_frame_is_a_rigid_view_of_the_scan(tiny: Path):
    """Matched frame nodes keep their pairwise distances (camera vs world frame)."""
    ok = 0
    for f in find_pickles(tiny)["training", "self"]:
        for s in load_scannet_sg_pickle(f):
            m = s["matches0"]
            idx = np.flatnonzero(m >= 0)
            if len(idx) < 3 or len(np.unique(m[idx])) < len(idx):
                continue
            p0, p1 = s["keypoints0"][idx], s["keypoints1"][m[idx]]
            d0 = np.linalg.norm(p0[:, None] - p0[None], axis=-1)
            d1 = np.linalg.norm(p1[:, None] - p1[None], axis=-1)
            iu = np.triu_indices(len(idx), 1)
            ok += np.corrcoef(d0[iu], d1[iu])[0, 1] > 0.5
            # but not the same coordinates: the frame is in the camera frame
            assert np.abs(p0 - p1).max() > 1e-3
    assert ok >= 5


def test_visibility_occlusion_by_a_box_in_front():
    cfg = make_config("tiny")
    # OpenCV camera looking along +x: columns right = -y, down = -z, forward = +x
    R = np.stack([[0, -1.0, 0], [0, 0, -1.0], [1.0, 0, 0]], 1)
    centre = np.array([[4.0, 0, 1.5], [2.0, 0, 1.5], [4.0, 3.0, 1.5]])
    size = np.array([[0.5, 0.5, 0.5], [0.3, 1.5, 1.5], [0.5, 0.5, 0.5]])
    rot = rot_z(np.zeros(3))
    frac, lo, hi = visibility(
        centre, rot, size, np.ones(3, bool), R, np.array([0.0, 0, 1.5]), cfg
    )
    assert frac[0] == 0  # hidden behind the wall-like box 1
    assert frac[1] == 1  # fully in view
    assert frac[2] == 0  # outside the field of view
    frac, _, _ = visibility(
        centre,
        rot,
        size,
        np.array([True, False, True]),
        R,
        np.array([0.0, 0, 1.5]),
        cfg,
    )
    assert frac[0] == 1  # the occluder is absent in this scan
    np.testing.assert_allclose(hi[1], 0.45)


def test_trajectory_has_pitch_and_roll():
    cfg = make_config("default")
    room = make_room(0, "training", 0, cfg, False)
    R, cam = trajectory(room, cfg, np.random.default_rng(0))
    np.testing.assert_allclose(
        R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-9
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    forward_z = R[:, 2, 2]  # z component of the optical axis: pitch
    right_z = R[:, 2, 0]  # z component of the x axis: roll
    assert forward_z.min() < -0.3 and np.abs(right_z).max() > 0.05
    assert (np.abs(cam[:, :2]) < room.dims[:2] / 2).all()


def test_rooms_use_the_vocabulary_with_repeats():
    cfg = make_config("default")
    vocab = load_vocabulary()
    counts = []
    for i in range(20):
        room = make_room(i, "training", 0, cfg, False)
        assert set(room.labels) <= set(vocab.names)
        _, c = np.unique(room.labels, return_counts=True)
        counts.append(c.max())
        half = room.dims / 2
        st = room.states[0]
        assert (np.abs(st.center[:, :2]) <= half[:2] + 1e-6).all()
        assert (st.center[:, 2] > 0).all() and (st.center[:, 2] < room.dims[2]).all()
        assert 2 <= room.num_scans <= 3
    assert np.mean(counts) >= 3  # common labels have many instances


def _check_paper_statistics(
    root: Path, tol_nodes: float, tol_vl: float, m2o: tuple[float, float]
) -> None:
    st = dataset_stats(root)
    for (split, kind), g in st["groups"].items():
        if kind in ("self", "cross") and split == "training":
            assert g["n0"][0] == pytest.approx(4.5, rel=tol_nodes), (split, kind)
            assert g["n1"][0] == pytest.approx(22.2, rel=tol_nodes), (split, kind)
            assert m2o[0] <= g["m2o"] <= m2o[1], (split, kind, g["m2o"])
        if kind == "subscan" and split == "training":
            mean = (g["n0"][0] + g["n1"][0]) / 2
            assert mean == pytest.approx(17.3, rel=tol_nodes)
            assert g["m2o"] == 0
            assert sum(g["overlap_hist"][:5]) > 0.1 * g["pairs"]  # spread over (0,1]
    vl = st["maps"]["training"]["vl"]
    assert vl["same_mean"] == pytest.approx(0.958, abs=tol_vl)
    assert vl["diff_mean"] == pytest.approx(0.815, abs=tol_vl)
    assert vl["same_std"] == pytest.approx(0.028, abs=tol_vl)
    assert vl["diff_std"] == pytest.approx(0.069, abs=tol_vl)
    labels = st["maps"]
    assert labels["test_open_vocab"]["labels"] >= 3 * labels["test"]["labels"]


def test_statistics_of_a_small_set(tmp_path: Path):
    """Same generator parameters as the default, fewer scenes: looser tolerances."""
    root = generate(
        tmp_path / "small",
        seed=0,
        progress=False,
        n_train=12,
        n_val=1,
        n_test=2,
        frames_per_scan=10,
        subscans_per_pair=4,
    )
    _check_paper_statistics(root, tol_nodes=0.25, tol_vl=0.04, m2o=(1.0, 8.0))


@pytest.mark.slow
def test_statistics_of_the_default_preset(tmp_path: Path):
    root = generate(tmp_path / "default", seed=0, progress=False)
    _check_paper_statistics(root, tol_nodes=0.15, tol_vl=0.03, m2o=(3.0, 5.0))


def test_config_overrides_are_type_checked():
    cfg = make_config("default")
    assert cfg.replace(piece=[0.3, 0.7]).piece == (0.3, 0.7)
    assert cfg.replace(vl_view=1).vl_view == 1.0
    assert cfg.replace(n_aliases=[2, 3]).n_aliases == (2, 3)
    for bad in (
        {"piece": "(0.2,0.65)"},  # a string from the command line, not JSON
        {"piece": [0.2]},
        {"n_val": 2.5},
        {"n_aliases": [2.5, 3]},
        {"vl_view": True},
        {"p_fuse": "high"},
    ):
        (name,) = bad
        with pytest.raises(TypeError, match=f"parameter {name}"):
            cfg.replace(**bad)
    with pytest.raises(TypeError, match="unknown"):
        cfg.replace(vl_veiw=0.4)
    with pytest.raises(ValueError, match="subscan_max_views must be >= 1"):
        cfg.replace(subscan_max_views=0)


def _shard_arrays(d: Path) -> dict[str, np.ndarray]:
    return {p.stem: np.load(p) for p in sorted(d.glob("*.npy"))}


def _kind_scene(name: str) -> tuple[str, str]:
    """`data_list_[open_vocab_]<kind>_matching_<A>_<B>` -> (kind, "A_B")."""
    head, tail = name.split("_matching_")
    return head.rsplit("_", 1)[1], tail


def test_compact_layout_equals_the_converted_released_layout(tiny: Path, tmp_path):
    """The generator's shards hold exactly what converting its pickles gives:
    same graphs, edges, features (float16), text table and ground truth."""
    from sga.data.cache import read_compact_index
    from sga.data.datamodule import ScanNetSGDataModule

    compact = generate(
        tmp_path / "compact", seed=3, preset="tiny", layout="compact", progress=False
    )
    assert not list(compact.rglob("*.pkl"))
    assert not list(compact.rglob("topology_map.json"))
    dm = ScanNetSGDataModule(root=str(tiny), cache_dir=str(tmp_path / "cache"))
    released = dm._convert()
    _, by_split = read_compact_index(compact)
    for split, rows in by_split.items():
        mine = {(group, _kind_scene(d.name)): d for d, _, group in rows}
        theirs = {
            (src.group, _kind_scene(src.path.stem)): d
            for src, d in zip(dm._sources[split], released.get(split, []), strict=True)
        }
        assert mine.keys() == theirs.keys() and mine, split
        for key, d in mine.items():
            a, b = _shard_arrays(d), _shard_arrays(theirs[key])
            assert a.keys() == b.keys()
            for name in a:
                np.testing.assert_array_equal(a[name], b[name], err_msg=f"{key} {name}")
            ia = json.loads((d / "info.json").read_text())
            ib = json.loads((theirs[key] / "info.json").read_text())
            for field in ("pairs", "graphs", "frame_id", "scene0", "scene1", "k"):
                assert ia[field] == ib[field], (key, field)


def test_statistics_of_a_compact_set_equal_the_released_ones(tiny: Path, tmp_path):
    compact = generate(
        tmp_path / "compact", seed=3, preset="tiny", layout="compact", progress=False
    )
    mine, theirs = dataset_stats(compact), dataset_stats(tiny)
    assert mine["groups"].keys() == theirs["groups"].keys()
    assert {g for _, g in mine["groups"]} >= {"self", "cross", "subscan"}
    for key, a in mine["groups"].items():
        b = theirs["groups"][key]
        for field in ("pairs", "n0", "n1", "m2o", "matched_frac0", "overlap_hist"):
            assert a.get(field) == pytest.approx(b.get(field)), (key, field)
        # VL features are stored as float16
        assert a["match_cos"] == pytest.approx(b["match_cos"], abs=1e-3), key
    assert mine["maps"] == {}  # the compact layout has no topology maps


def test_compact_shards_store_each_scan_graph_and_label_once(tmp_path):
    from sga.data.cache import Shard, read_compact_index

    root = generate(
        tmp_path / "c", seed=3, preset="tiny", layout="compact", progress=False
    )
    _, by_split = read_compact_index(root)
    d = next(d for d, _, group in by_split["training"] if group == "self")
    shard = Shard(d)
    scans = np.unique(shard.g1)
    assert len(scans) == len(set(shard.info["scene1"]))  # one graph per scan
    assert shard.info["graphs"] == len(scans) + len(np.unique(shard.g0))
    # one text row per label string: far fewer rows than nodes
    assert shard.text_table.shape[0] < shard.nodes["pos"].shape[0] / 3


def test_datamodule_trains_from_a_compact_synthetic_set_and_re_edges(tmp_path):
    from sga.data.datamodule import ScanNetSGDataModule

    kw = dict(cache_dir=str(tmp_path), synth_preset="tiny", batch_size=8)
    dm = ScanNetSGDataModule(synth_layout="compact", **kw)
    dm.prepare_data()
    dm.setup("fit")
    assert (dm.data_root / "shards" / "index.json").is_file()
    b = next(iter(dm.train_dataloader()))
    assert pair_count(b) == 8 and b.text0.shape[1] == 384
    # another k: the shards are copied with new edges, the stored ones untouched
    dm8 = ScanNetSGDataModule(synth_layout="compact", k=8, max_dist=None, **kw)
    dm8.prepare_data()
    dm8.setup("fit")
    b8 = dm8.datasets["training"][0].cache.batch(np.arange(8))
    b4 = dm.datasets["training"][0].cache.batch(np.arange(8))
    assert b8.edge_index1.shape[1] > b4.edge_index1.shape[1]
    np.testing.assert_array_equal(b8.vl1.numpy(), b4.vl1.numpy())
    src = dm.datasets["training"][0].cache.shards[0].path
    assert json.loads((src / "info.json").read_text())["k"] == 4


def test_each_synthetic_layout_has_its_own_folder(tmp_path):
    """Switching layouts never regenerates over the other one."""
    from sga.data.datamodule import ScanNetSGDataModule

    def name(preset: str, layout: str | None) -> str:
        dm = ScanNetSGDataModule(
            cache_dir=str(tmp_path), synth_preset=preset, synth_layout=layout
        )
        return dm.data_root.name

    assert name("paper", None) == name("paper", "compact") == "synth-paper-seed0"
    assert name("paper", "released") == "synth-paper-released-seed0"
    assert name("default", None) == name("default", "released")
    assert name("default", "compact") == "synth-default-compact-seed0"


def test_two_concurrent_runs_to_one_folder_never_replace_each_other(tmp_path):
    """Two `sga.data.synth` runs of different datasets to one folder at once,
    without --overwrite (started while the folder is locked, so both are past
    their start-up when it is released): the first makes its dataset, the
    second then finds another dataset there and refuses (exit 2). Before the
    lock both passed the emptiness check and the later replaced the earlier."""
    import os
    import subprocess
    import sys
    import time

    from sga.data.durable import is_complete, writer_lock

    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "sga.data.synth", "--out", str(out)]
    cmd += ["--preset", "tiny", "--scenes", "1", "0", "0", "--no-progress"]
    logs = [tmp_path / f"{i}.log" for i in range(2)]
    with contextlib.ExitStack() as stack, writer_lock(out):
        procs = [
            subprocess.Popen(
                [*cmd, "--seed", str(seed)],
                stdout=subprocess.DEVNULL,
                stderr=stack.enter_context(log.open("w")),
                env={**os.environ, "OMP_NUM_THREADS": "1"},
            )
            for seed, log in enumerate(logs)
        ]
        deadline = time.monotonic() + 300
        while not all("waiting for another process" in g.read_text() for g in logs):
            assert time.monotonic() < deadline, [g.read_text()[-500:] for g in logs]
            assert all(p.poll() is None for p in procs), [g.read_text() for g in logs]
            time.sleep(0.2)
    codes = [p.wait(timeout=300) for p in procs]
    assert sorted(codes) == [0, 2], [g.read_text()[-1000:] for g in logs]
    winner = codes.index(0)
    assert "holds another dataset" in logs[1 - winner].read_text()
    assert is_complete(out)
    desc = json.loads((out / "meta_data" / "generator.json").read_text())
    assert desc["seed"] == winner


def test_a_trajectory_fixture_and_its_map_alone_agree():
    """`map_graph` is the map of `trajectory_frames` (a distractor place of
    bench_relocalize), and each frame's objects lie where its pose puts them in
    the map: mostly within half a metre of a map node of the same label."""
    from sga.data.synth.label_features import label_features
    from sga.data.synth.scenes import map_graph, trajectory_frames

    cfg = make_config("default")
    room = make_room(80_000, "test", 0, cfg, False)
    feats = label_features(sorted(room.strings()), 0, cfg)
    m, frames = trajectory_frames(room, feats, cfg, 0, scan=1, map_scan=0)
    alone = map_graph(room, feats, cfg, 0)
    assert alone.names == m.names
    np.testing.assert_allclose(alone.pos.numpy(), m.pos.numpy())
    close = seen = 0
    for f, T in frames:
        if not f.num_nodes:
            continue
        p = f.pos.double().numpy() @ T[:3, :3].T + T[:3, 3]
        d = np.linalg.norm(p[:, None] - m.pos.double().numpy()[None], axis=2)
        same = np.array(f.names)[:, None] == np.array(m.names)[None]
        close += int((np.where(same, d, np.inf).min(1) < 0.5).sum())
        seen += f.num_nodes
    assert seen > 50 and close / seen > 0.8  # 0.85: partly seen boxes move
