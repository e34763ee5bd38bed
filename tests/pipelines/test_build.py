"""`python -m sga.build` on the shared scans: output loads with sga.data readers."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from sga.build import main
from sga.data.io import check_sample, load_scannet_sg_pickle, read_topology_map

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "scannet"


def test_build_writes_loadable_scannet_sg(tmp_path: Path, capsys) -> None:
    if not (DATA / "scans" / "scene0000_01").is_dir():
        pytest.skip("shared ScanNet scans not available")
    out = tmp_path / "sg"
    main(["--scans", str(DATA / "scans"), "--out", str(out), "--split", "training"])
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed["pairs"] == {"cross_0": 3, "self_0": 3, "subscan_0": 1}
    rep = json.loads((out / "build_report.json").read_text())
    assert rep["num_skipped_frames"] == 0
    reg = rep["scans"]["scene0000_01"]["registration_to_00"]
    assert reg["quality"]["0.05"]["fitness"] >= 0.6
    g0 = read_topology_map(out / "scans" / "scene0000_00" / "topology_map.json")
    assert len(g0) == rep["scans"]["scene0000_00"]["nodes"] and g0.text.shape[1] == 384
    clouds = np.load(out / "scans" / "scene0000_00" / "instance_clouds.npz")
    assert sorted(clouds.files) == sorted(g0.ids)
    T = np.load(out / "scans" / "scene0000_01" / "transformation.npy")
    assert T.shape == (4, 4) and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))
    with open(
        out / "scans" / "scene0000_01" / "matched_instance_correspondence_to_00.csv"
    ) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) >= 30
    g1 = read_topology_map(out / "scans" / "scene0000_01" / "topology_map.json")
    n1 = dict(zip(g1.ids, g1.names, strict=True))
    n0 = dict(zip(g0.ids, g0.names, strict=True))
    assert all(n1[r["instance_id"]] == n0[r["instance_id_00"]] for r in rows)
    scale = json.loads((out / "meta_data" / "meta_data.json").read_text())["scale"]
    for kind in ("self", "cross", "subscan"):
        p = out / "pkl" / "training" / f"data_list_{kind}_matching_0_0.pkl"
        samples = load_scannet_sg_pickle(p)
        for i, s in enumerate(samples):
            arr = check_sample(s, p, i)
            assert arr["descriptors0"].shape[1] == 256
            assert 0 <= arr["keypoints0"].min() and arr["keypoints1"].max() <= 1
            m = arr["matches0"]
            assert (m >= 0).sum() >= 3
            if kind == "self":  # frame nodes are the scan's instances: all matched
                assert (m >= 0).all()
                assert s["frame_scene"] == s["scene_graph_id"] == "scene0000_00"
            # matched nodes carry the same label text
            t0, t1 = arr["text_embedding0"], arr["text_embedding1"]
            cos = (t0[m >= 0] * t1[m[m >= 0]]).sum(1)
            assert np.all(cos > 0.999)
        if kind == "subscan":
            d = np.linalg.norm(arr["bbox0"][m >= 0] - arr["bbox1"][m[m >= 0]], axis=1)
            assert np.median(d) * scale < 0.3
    # the DataModule reads the built dataset
    from sga.data.datamodule import ScanNetSGDataModule

    dm = ScanNetSGDataModule(
        root=str(out), task="all", batch_size=4, cache_dir=str(tmp_path / "cache")
    )
    dm.prepare_data()
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert batch.pos0.shape[1] == 3 and batch.text0.shape[1] == 384
    assert torch.isfinite(batch.pos1).all() and (batch.matches0 >= 0).any()
