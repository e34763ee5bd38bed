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


def _greedy_reference(parts, cfg):  # noqa: ANN001, ANN202
    """The fusion's greedy pass one node at a time, as first written: (names,
    lo, hi, text, members) of parts already in one frame, and how many parts
    had two nodes wanting one submap node."""
    from sga.geometry.node_fusion import _unit

    names, lo, hi, text, count, members = [], [], [], [], [], []
    contested = 0
    for k, g in enumerate(parts):
        glo, ghi = g.aabbs()
        score = np.full((g.num_nodes, len(names)), -1.0)
        if names:
            L, H, X = np.array(lo), np.array(hi), np.array(text)
            iou = box_iou(glo, ghi, L, H)
            near = np.linalg.norm((glo + ghi)[:, None] / 2 - (L + H)[None] / 2, axis=-1)
            same = g.unit @ _unit(X).T >= cfg.text_thr
            ok = same & (near <= cfg.centre_dist) & (iou >= cfg.iou_thr)
            score = np.where(ok, iou, -1.0)
            wanted = score.argmax(1)[score.max(1) >= 0]
            contested += len(set(wanted.tolist())) < len(wanted)
        taken = set()
        for i in np.argsort(-score.max(1, initial=-1.0), kind="stable"):
            row = score[i].copy()
            row[list(taken)] = -1.0
            j = int(row.argmax()) if row.size else -1
            if j >= 0 and row[j] >= 0:
                taken.add(j)
                w = count[j]
                lo[j], hi[j] = np.minimum(lo[j], glo[i]), np.maximum(hi[j], ghi[i])
                text[j] = (text[j] * w + g.text[i]) / (w + 1)
                count[j] += 1
                members[j].append((k, g.ids[i]))
            else:
                names.append(g.names[i])
                lo.append(glo[i])
                hi.append(ghi[i])
                text.append(g.text[i].copy())
                count.append(1)
                members.append([(k, g.ids[i])])
    return names, np.array(lo), np.array(hi), np.array(text), members, contested


def test_the_fusion_equals_its_greedy_pass_one_node_at_a_time():
    """Nodes that want distinct submap nodes are merged at once; where two want
    one, the greedy pass decides: the submap is the same, bit for bit."""
    from sga.geometry.fusion import FusionConfig
    from sga.geometry.node_fusion import Boxes, fuse_boxes

    rng = np.random.default_rng(5)
    protos = rng.standard_normal((3, 384))
    merged = contested = 0
    for trial in range(40):
        parts = []
        for _ in range(int(rng.integers(1, 12))):
            n = int(rng.integers(0, 9))
            lab = rng.integers(0, 2, n)
            g = _graph(
                [f"l{c}" for c in lab],
                rng.uniform(0, 0.6 + trial / 40, (n, 3)),
                rng.uniform(0.3, 1.2, (n, 3)),
            )
            g.text = torch.as_tensor(protos[lab] + 0.3 * rng.standard_normal((n, 384)))
            parts.append(Boxes.of(g))
        cfg = FusionConfig()
        got = fuse_boxes(parts, None, cfg)
        names, lo, hi, text, members, c = _greedy_reference(parts, cfg)
        assert got.names == names and got.meta["members"] == members
        if names:
            np.testing.assert_array_equal(got.pos.numpy(), (lo + hi) / 2)
            np.testing.assert_array_equal(got.size.numpy(), hi - lo)
            np.testing.assert_array_equal(got.text.numpy(), text)
        merged += sum(len(m) > 1 for m in members)
        contested += c
    assert merged > 50 and contested > 10  # both ways through were taken
