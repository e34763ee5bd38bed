"""Box-only fusion of frame graphs into a submap: one object seen twice is one
node, its box the union; different objects stay apart."""

from __future__ import annotations

import numpy as np
import pytest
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


def _reference_fuse(parts, poses, cfg):
    """The fold of the module docstring, one node at a time in numpy: each
    part's nodes, best overlap first, merge into the untaken submap node of
    highest IoU (ties: the first) or are added."""
    from sga.geometry.node_fusion import _unit

    names, lo, hi, text, vl, count, members = [], [], [], [], [], [], []
    for k, (g, T) in enumerate(zip(parts, poses, strict=True)):
        if not g.num_nodes:
            continue
        glo, ghi = g.aabbs(T)
        n = len(names)
        score = np.full((g.num_nodes, n), -1.0)
        for i in range(g.num_nodes):
            for j in range(n):
                near = np.linalg.norm((glo[i] + ghi[i]) / 2 - (lo[j] + hi[j]) / 2)
                if g.text is not None:
                    same = float(g.unit[i] @ _unit(text[j][None])[0]) >= cfg.text_thr
                else:
                    same = g.names[i] == names[j]
                iou = box_iou(glo[i : i + 1], ghi[i : i + 1], lo[j][None], hi[j][None])
                if same and near <= cfg.centre_dist and iou[0, 0] >= cfg.iou_thr:
                    score[i, j] = iou[0, 0]
        taken = set()
        for i in np.argsort(-score.max(1, initial=-1.0), kind="stable"):
            free = [j for j in range(n) if j not in taken and score[i, j] >= 0]
            if free:
                j = max(free, key=lambda j: (score[i, j], -j))
                taken.add(j)
                w = count[j]
                lo[j], hi[j] = np.minimum(lo[j], glo[i]), np.maximum(hi[j], ghi[i])
                if g.text is not None:
                    text[j] = (text[j] * w + g.text[i]) / (w + 1)
                if g.vl is not None:
                    vl[j] = (vl[j] * w + g.vl[i]) / (w + 1)
                count[j] += 1
                members[j].append((k, g.ids[i]))
                continue
            names.append(g.names[i])
            lo.append(glo[i].copy()), hi.append(ghi[i].copy())
            text.append(None if g.text is None else g.text[i].copy())
            vl.append(None if g.vl is None else g.vl[i].copy())
            count.append(1)
            members.append([(k, g.ids[i])])
    return names, np.array(lo), np.array(hi), text, vl, count, members


@pytest.mark.parametrize("with_text", [True, False])
def test_the_fold_equals_a_reference_one_node_at_a_time(with_text):
    """fuse_boxes (its compiled fold) against the rule applied node by node, on
    crowded random parts (many overlaps, alike texts, repeated names, empty
    parts); and the fold's plain loops, uncompiled, give the same."""
    from sga.geometry import node_fusion
    from sga.geometry.fusion import FusionConfig
    from sga.geometry.node_fusion import Boxes, fuse_boxes
    from sga.geometry.rigid import random_rigid

    rng = np.random.default_rng(7)
    cfg = FusionConfig()
    labels = ["table", "chair", "lamp"]
    basis = rng.normal(size=(3, 16))
    for trial in range(6):
        parts, poses = [], []
        for _ in range(int(rng.integers(1, 14))):
            n = int(rng.integers(0, 6))
            lab = rng.integers(0, 3, n)
            g = _graph(
                [labels[k] for k in lab],
                rng.uniform(0, 1.0, (n, 3)),
                rng.uniform(0.3, 1.2, (n, 3)),
            )
            if with_text:
                g.text = torch.as_tensor(basis[lab] + 0.3 * rng.normal(size=(n, 16)))
            g.vl = torch.as_tensor(rng.normal(size=(n, 8)))
            parts.append(Boxes.of(g))
            poses.append(random_rigid(rng, 30.0, 0.2))
        got = fuse_boxes(parts, poses, cfg)
        names, lo, hi, text, vl, count, members = _reference_fuse(parts, poses, cfg)
        assert got.names == names and got.meta["members"] == members
        assert got.meta["observations"] == count
        if names:
            np.testing.assert_allclose(got.pos.numpy(), (lo + hi) / 2, atol=1e-12)
            np.testing.assert_allclose(got.size.numpy(), hi - lo, atol=1e-12)
            np.testing.assert_allclose(got.vl.numpy(), np.stack(vl), atol=1e-6)
            if with_text:
                np.testing.assert_allclose(got.text.numpy(), np.stack(text), atol=1e-6)
        if trial == 0:  # the plain loops, without numba
            kernel = node_fusion._fold_kernel
            node_fusion._fold_kernel = lambda: node_fusion._fold
            try:
                plain = fuse_boxes(parts, poses, cfg)
            finally:
                node_fusion._fold_kernel = kernel
            assert plain.meta["members"] == got.meta["members"]
            torch.testing.assert_close(plain.pos, got.pos, atol=0, rtol=0)
    assert max(len(m) for m in members) > 2  # objects seen in several parts


def test_one_pose_per_part_or_a_clear_error():
    from sga.geometry.node_fusion import Boxes, fuse_boxes

    a = Boxes.of(_graph(["table"], [[0, 0, 0]], [[1.0, 1, 1]]))
    with pytest.raises(ValueError):
        fuse_boxes([a, a, a], [np.eye(4)] * 2)
