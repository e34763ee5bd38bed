"""Box-only fusion of frame graphs into a submap: one object seen twice is one
node, its box the union; different objects stay apart."""

from __future__ import annotations

import numpy as np
import torch

from sga.data.scene_graph import SceneGraph
from sga.geometry.node_fusion import aabbs, box_iou, fuse_graphs


def _graph(names, pos, size):
    n = len(names)
    rot = torch.zeros(n, 4, dtype=torch.float64)
    rot[:, 3] = 1
    return SceneGraph(
        ids=[str(i) for i in range(n)],
        names=names,
        pos=np.asarray(pos, float),
        size=np.asarray(size, float),
        rot=rot,
    )


def test_box_iou_by_hand():
    lo = np.array([[0.0, 0, 0]])
    hi = np.array([[2.0, 1, 1]])
    assert box_iou(lo, hi, lo, hi)[0, 0] == 1.0
    assert box_iou(lo, hi, lo + [1, 0, 0], hi + [1, 0, 0])[0, 0] == 1 / 3
    assert box_iou(lo, hi, lo + [5, 0, 0], hi + [5, 0, 0])[0, 0] == 0.0


def test_a_rotated_box_is_held_by_its_axis_aligned_box():
    g = _graph(["table"], [[0, 0, 0]], [[2.0, 1.0, 1.0]])
    g.rot[0] = torch.tensor([0, 0, np.sin(np.pi / 8), np.cos(np.pi / 8)])  # 45 deg
    lo, hi = aabbs(g)
    half = (1.0 + 0.5) * np.cos(np.pi / 4)  # half extents 1 and 0.5, turned
    assert np.allclose(hi[0], [half, half, 0.5]) and np.allclose(lo[0], -hi[0])


def test_two_views_of_one_table_fuse_and_a_chair_stays():
    a = _graph(
        ["table", "chair"], [[0, 0, 0.4], [3, 0, 0.4]], [[1.0, 1, 0.8], [0.5, 0.5, 0.8]]
    )
    b = _graph(["table"], [[0.6, 0, 0.4]], [[1.0, 1, 0.8]])  # the other half
    sub = fuse_graphs([a, b])
    assert sub.names == ["table", "chair"]
    assert np.allclose(sub.size[0].numpy(), [1.6, 1, 0.8])  # the union
    assert np.allclose(sub.pos[0].numpy(), [0.3, 0, 0.4])
    assert sub.meta["observations"] == [2, 1]
    assert sub.meta["members"][0] == [(0, "0"), (1, "0")]
    # a different label at the same place is another object
    c = _graph(["lamp"], [[0.0, 0, 0.4]], [[1.0, 1, 0.8]])
    assert fuse_graphs([a, c]).num_nodes == 3


def test_graphs_read_once_and_moved_fuse_as_the_moved_graphs():
    from sga.geometry.node_fusion import Boxes, fuse_boxes
    from sga.geometry.rigid import random_rigid

    rng = np.random.default_rng(3)
    labels = ["table", "chair", "lamp"]
    graphs, poses = [], []
    for _ in range(12):
        n = int(rng.integers(0, 5))
        g = _graph(
            [labels[k] for k in rng.integers(0, 3, n)],
            rng.uniform(0, 1.5, (n, 3)),
            rng.uniform(0.3, 1.2, (n, 3)),
        )
        q = rng.normal(size=(n, 4))
        g.rot[:] = torch.as_tensor(q / np.linalg.norm(q, axis=1, keepdims=True))
        graphs.append(g)
        poses.append(random_rigid(rng, 60.0, 0.3))
    want = fuse_graphs([g.transform(T) for g, T in zip(graphs, poses, strict=True)])
    got = fuse_boxes([Boxes.of(g) for g in graphs], poses)
    assert got.names == want.names and got.num_nodes > 4
    assert got.meta["members"] == want.meta["members"]
    np.testing.assert_allclose(got.pos.numpy(), want.pos.numpy(), atol=1e-5)
    np.testing.assert_allclose(got.size.numpy(), want.size.numpy(), atol=1e-5)


def test_a_part_without_nodes_keeps_the_others_features():
    from dataclasses import replace

    from sga.geometry.node_fusion import Boxes, fuse_boxes

    a = _graph(["table", "chair"], [[0, 0, 0], [3, 0, 0]], [[1.0, 1, 1]] * 2)
    a = replace(a, vl=torch.ones(2, 8), meta={"upright": True})
    empty = a.subgraph([])
    empty = replace(empty, vl=None, meta={})  # as a file without objects reads
    sub = fuse_boxes([Boxes.of(a), Boxes.of(empty)])
    assert sub.vl is not None and sub.vl.shape == (2, 8)
    assert sub.meta.get("upright") is True
