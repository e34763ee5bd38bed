"""`python -m sga.build` on the shared scans: output loads with sga.data readers."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from sga.data.io import check_sample, load_scannet_sg_pickle, read_topology_map

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "scannet"


def test_build_writes_loadable_scannet_sg(shared_build: Path, tmp_path: Path) -> None:
    out = shared_build
    rep = json.loads((out / "build_report.json").read_text())
    assert rep["pairs"] == {"cross_0": 3, "self_0": 3, "subscan_0": 1}
    assert rep["num_skipped_frames"] == 0
    reg = rep["scans"]["scene0000_01"]["registration_to_00"]
    assert reg["quality"]["0.05"]["fitness"] >= 0.6
    g0 = read_topology_map(out / "scans" / "scene0000_00" / "topology_map.json")
    assert len(g0) == rep["scans"]["scene0000_00"]["nodes"] and g0.text.shape[1] == 384
    with np.load(out / "scans" / "scene0000_00" / "instance_clouds.npz") as clouds:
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
        p = out / "pkl" / f"data_list_{kind}_matching_0_0.pkl"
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
    with pytest.warns(UserWarning, match="held out training pairs by pair"):
        dm.setup("fit")  # two scans of one room: no validation or test scene
    batch = next(iter(dm.train_dataloader()))
    assert batch.pos0.shape[1] == 3 and batch.text0.shape[1] == 384
    assert torch.isfinite(batch.pos1).all() and (batch.matches0 >= 0).any()


def test_a_few_scans_without_val_or_test_scenes_are_split_by_pair(
    shared_build: Path, tmp_path: Path
) -> None:
    """Two scans of one room have no validation or test scene: the DataModule
    holds training pairs out by pair (and warns) instead of failing at fit."""
    from sga.data import ScanNetSGDataModule

    def split(seed: int) -> dict[str, dict[str, np.ndarray]]:
        dm = ScanNetSGDataModule(
            root=str(shared_build), seed=seed, cache_dir=str(tmp_path / "cache")
        )
        dm.prepare_data()
        with pytest.warns(UserWarning, match="held out training pairs by pair"):
            dm.setup("fit")
        return {
            sp: {d.name: d.indices for d in dm.datasets[sp]}
            for sp in ("training", "validation", "test")
        }

    a = split(0)
    assert sorted(a["validation"]) == sorted(a["test"]) == ["cross", "self"]
    held = np.concatenate([*a["validation"].values(), *a["test"].values()])
    assert len(held) == 4 and len(np.unique(held)) == 4  # 1 per group and split
    train = a["training"]["train"]
    assert len(train) == 2 and not set(train) & set(held)  # 6 F2S pairs in all
    b = split(0)  # deterministic for a seed
    assert all(np.array_equal(b[sp][g], a[sp][g]) for sp in a for g in a[sp])


def test_one_epoch_fit_on_the_built_scans(
    shared_build: Path, tmp_path: Path, monkeypatch
) -> None:
    """`sga.build` of the two shared scans, then `sga.fit fit --config demo.yaml
    --data.root OUT --trainer.max_epochs=1`: trains, validates, checkpoints
    (and the shipped configs accept `--trainer.enable_progress_bar=false`)."""
    from sga.fit import main as fit_main

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SGA_CACHE_DIR", str(tmp_path / "cache"))
    with pytest.warns(UserWarning, match="held out training pairs by pair"):
        cli = fit_main(
            [
                "fit",
                "--config",
                "demo.yaml",
                f"--data.root={shared_build}",
                "--trainer.max_epochs=1",
                "--trainer.logger=false",
                "--trainer.enable_progress_bar=false",  # a plain Lightning flag
            ]
        )
    assert cli.trainer.current_epoch == 1
    assert torch.isfinite(cli.trainer.callback_metrics["val/f1"])
    assert Path(cli.trainer.checkpoint_callback.last_model_path).is_file()
