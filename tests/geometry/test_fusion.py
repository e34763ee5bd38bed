"""Multiview fusion on synthetic partial views with a known answer."""

from __future__ import annotations

import numpy as np

from sga.geometry.fusion import (
    FusionConfig,
    Instance,
    fuse_instances,
    fused_graph,
    merge,
)


def _box(centre, size, n, rng):
    return (rng.random((n, 3)) - 0.5) * np.asarray(size) + centre


def _onehot(i: int, d: int = 8) -> np.ndarray:
    v = np.zeros(d)
    v[i] = 1.0
    return v


def test_merge_averages_features_by_count() -> None:
    a = Instance(np.zeros((5, 3)), "cup", _onehot(0), np.array([1.0, 0]), count=3)
    b = Instance(np.ones((5, 3)), "mug", _onehot(1), np.array([0.0, 1]), count=1)
    m = merge(a, b, voxel=0.5)
    np.testing.assert_allclose(m.vl, [0.75, 0.25])
    np.testing.assert_allclose(m.text[:2], [0.75, 0.25])
    assert m.count == 4 and m.name == "cup" and len(m.points) == 2


def test_fusion_merges_views_removes_duplicates_and_keeps_distinct_objects() -> None:
    rng = np.random.default_rng(0)
    table = _box([0, 0, 0.3], [1.2, 0.8, 0.6], 6000, rng)
    # a tablecloth overlapping the table's top: same place, different text
    cloth = _box([0, 0, 0.59], [1.2, 0.8, 0.04], 2000, rng)
    chair = _box([2.0, 0, 0.45], [0.5, 0.5, 0.9], 3000, rng)
    t_table, t_cloth, t_chair = _onehot(0), _onehot(1), _onehot(2)
    left, right = table[:, 0] < -0.1, table[:, 0] > 0.1
    frames = [
        [Instance(table[left], "table", t_table), Instance(chair, "chair", t_chair)],
        # the right half does not overlap the left half: a duplicate table starts
        [Instance(table[right], "table", t_table), Instance(cloth, "cloth", t_cloth)],
        # a full view of the table overlaps one half; post-merging joins the other
        [Instance(table, "table", t_table), Instance(np.zeros((0, 3)), "x", t_chair)],
        [Instance(chair[chair[:, 2] > 0.3], "chair", t_chair)],
    ]
    cfg = FusionConfig(iou_thr=0.3, text_thr=0.9)
    fused, stats = fuse_instances(frames, cfg)
    assert stats["observations"] == 7 and stats["skipped_empty"] == 1
    assert stats["sequential"] == 4 and stats["post_merged"] == 1
    assert sorted(i.name for i in fused) == ["chair", "cloth", "table"]
    by = {i.name: i for i in fused}
    assert by["table"].count == 3 and by["chair"].count == 2
    assert sorted(by["table"].sources) == [(0, 0), (1, 0), (2, 0)]
    # merged points cover the whole table, downsampled to the 2 cm grid
    lo, hi = by["table"].points.min(0), by["table"].points.max(0)
    np.testing.assert_allclose(lo, [-0.6, -0.4, 0.0], atol=0.03)
    np.testing.assert_allclose(hi, [0.6, 0.4, 0.6], atol=0.03)
    assert len(by["table"].points) <= len(table)
    g = fused_graph(fused)
    j = g.names.index("table")
    np.testing.assert_allclose(np.sort(g.size[j].numpy()), [0.6, 0.8, 1.2], atol=0.05)
    np.testing.assert_allclose(g.text[j].numpy(), t_table, atol=1e-6)
    # without the text check the cloth would be swallowed by the table
    loose, _ = fuse_instances(frames, FusionConfig(iou_thr=0.01, text_thr=-1.0))
    assert len(loose) < len(fused)


def test_centre_distance_prefilter_blocks_far_pairs() -> None:
    rng = np.random.default_rng(1)
    a = _box([0, 0, 0], [4, 0.2, 0.2], 4000, rng)  # a long object seen twice
    frames = [
        [Instance(a, "rail", _onehot(0))],
        [Instance(a[a[:, 0] > 1], "rail", _onehot(0))],
    ]
    near, _ = fuse_instances(frames, FusionConfig(centre_dist=5.0, iou_thr=0.2))
    far, _ = fuse_instances(frames, FusionConfig(centre_dist=0.5, iou_thr=0.2))
    assert len(near) == 1 and len(far) == 2
