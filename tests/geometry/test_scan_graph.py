"""Scene graphs from labelled scans: real ScanNet scans against the shipped boxes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from sga.data import DataError
from sga.geometry import graph_from_labelled_points, instance_names, load_scan

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"
SCANS = DATA / "scannet" / "scans"


def test_synthetic_boxes_and_skips() -> None:
    rng = np.random.default_rng(0)
    boxes = {3: ([0, 0, 0], [1.0, 0.5, 0.8]), 7: ([3, 0, 0], [0.6, 0.3, 1.2])}
    xyz, ins = [], []
    for i, (c, s) in boxes.items():
        xyz.append((rng.random((3000, 3)) - 0.5) * s + c)
        ins.append(np.full(3000, i))
    xyz.append(rng.random((500, 3)) * 5)  # unannotated clutter
    ins.append(np.zeros(500, dtype=int))
    xyz.append(np.outer(np.linspace(0, 1, 40), [1, 1, 0]) + [0, 3, 0])  # a line
    ins.append(np.full(40, 9))
    xyz.append(rng.random((3, 3)) + [0, -3, 0])  # too few points
    ins.append(np.full(3, 11))
    xyz, ins = np.concatenate(xyz), np.concatenate(ins)
    names = {3: "table", 7: "chair", 9: "cable", 11: "cup"}
    g = graph_from_labelled_points(xyz, ins, names, text=False, voxel=0.02)
    assert g.ids == ["3", "7"] and g.names == ["table", "chair"]
    assert g.meta["skipped"] == {"too_few_points": ["11"], "degenerate": ["9"]}
    assert g.meta["num_skipped"] == 2
    for j, i in enumerate([3, 7]):
        c, s = boxes[i]
        np.testing.assert_allclose(g.pos[j].numpy(), c, atol=0.03)
        np.testing.assert_allclose(np.sort(g.size[j].numpy()), np.sort(s), atol=0.05)
    ext = g.meta["max_extent"]
    assert ext == pytest.approx(float((xyz.max(0) - xyz.min(0)).max()))
    np.testing.assert_allclose(
        np.array(g.meta["size_norm"]), g.size.numpy() / ext, rtol=1e-6
    )
    assert g.edge_index.shape == (2, 2)  # two nodes, 3 m apart, one edge each way
    with pytest.raises(DataError, match="no name"):
        graph_from_labelled_points(xyz, ins, {3: "table"}, text=False)


@pytest.mark.parametrize("scene", ["scene0000_00", "scene0000_01"])
def test_real_scan_matches_shipped_boxes(scene: str) -> None:
    if not (SCANS / scene).is_dir():
        pytest.skip(f"shared ScanNet scan {scene} not available")
    scan = load_scan(SCANS / scene)
    names = instance_names(scan.instance_ids, scan.sem_labels)
    g = graph_from_labelled_points(scan.xyz, scan.instance_ids, names)
    assert g.text.shape == (len(g), 384)
    assert torch.allclose(g.text.norm(dim=1), torch.ones(len(g)), atol=1e-4)
    assert "0" not in g.ids
    idx = {i: j for j, i in enumerate(g.ids)}
    centre_ok = size_ok = 0
    for box, bid in zip(scan.boxes, scan.box_ids, strict=True):
        j = idx.get(str(int(bid)))
        if j is None:
            continue
        centre_ok += np.linalg.norm(g.pos[j].numpy() - box[:3]) <= 0.25
        ours, ref = np.sort(g.size[j].numpy()), np.sort(box[3:6])
        size_ok += np.all(np.abs(ours - ref) <= 0.3 * ref + 0.05)
        # the box's NYU40 id names the same class as our majority vote
        assert g.names[j] == names[int(bid)]
    k = len(scan.boxes)
    assert centre_ok / k >= 0.85, (centre_ok, k)
    assert size_ok / k >= 0.80, (size_ok, k)
    # edges: k nearest within 3 m
    src, dst = g.edge_index
    assert ((g.pos[src] - g.pos[dst]).norm(dim=1) <= 3.0).all()
