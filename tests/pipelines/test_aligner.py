"""Aligner.from_config: an untrained aligner from the user's own training config."""

from __future__ import annotations

import pytest
import torch

from _pairs import tiny_graph
from sga.data.scene_graph import KNN_K, KNN_MAX_DIST, SceneGraph
from sga.models import DGSAEncoder, LightGlue3D
from sga.pipelines.aligner import Aligner


def test_from_config_builds_the_configs_model_with_linked_dims():
    al = Aligner.from_config("demo.yaml")
    assert isinstance(al.model.encoder, DGSAEncoder)
    assert isinstance(al.model.matcher, LightGlue3D)
    assert al.dims == (256, 384)
    assert (al.k, al.max_dist) == (KNN_K, KNN_MAX_DIST)
    assert al.mnn_threshold == 0.2
    # the encoder's out_dim is linked into the matcher, as sga.fit does
    assert al.config["matcher"]["init_args"]["dim"] == 128
    small = Aligner.from_config("demo.yaml", vl_dim=16, text_dim=8, k=3)
    assert small.dims == (16, 8) and small.k == 3


def test_from_config_matches_two_graphs():
    torch.manual_seed(0)
    al = Aligner.from_config("demo.yaml", vl_dim=16, text_dim=8)
    g = SceneGraph(
        ids=[str(i) for i in range(5)],
        names=["chair"] * 5,
        pos=torch.rand(5, 3) * 3,
        vl=torch.randn(5, 16),
        text=torch.randn(5, 8),
        size=torch.rand(5, 3),
    )
    # B is A with its nodes permuted: the untrained demo matcher (its zero-shot
    # prior on the raw features is the configured part that knows anything)
    # must find the permutation, through the config's encoder, matcher and MNN
    # (mutual nearest neighbours, no score threshold)
    perm = torch.tensor([3, 0, 4, 1, 2])
    b = SceneGraph(
        ids=[g.ids[i] for i in perm],
        names=[g.names[i] for i in perm],
        pos=g.pos[perm],
        vl=g.vl[perm],
        text=g.text[perm],
        size=g.size[perm],
    )
    out = al.match(g, b, allocator="mnn", threshold=0.0)  # untrained: low scores
    want = torch.argsort(perm)  # node i of A is node want[i] of B
    assert out["matches0"].tolist() == want.tolist()
    assert out["scores"].shape == (6, 6)
    p = out["scores"][:-1, :-1]
    assert (p[torch.arange(5), want] == p.max(1).values).all()


@pytest.mark.parametrize("frame_vl", [True, False])
def test_match_many_is_match_per_graph_in_one_batch(frame_vl):
    """A frame against maps of different sizes, encoded once (a database), in
    one batch: each pair's matches and scores (cut to its own sizes) are those
    of `match` alone, with and without VL features on either side."""
    torch.manual_seed(0)
    al = Aligner.from_config("demo.yaml", vl_dim=16, text_dim=8)
    frame = tiny_graph(4, 0, frame_vl, 16, 8)
    maps = [tiny_graph(n, 1 + n, n != 5, 16, 8) for n in (9, 5, 12)]
    db = al.database(maps)
    for allocator in ("mcf", "mnn"):
        many = al.match_many(frame, maps, allocator)
        sub = al.match_many(frame, db.graphs(torch.tensor([2, 0])), allocator)
        for got, k in zip(sub, (2, 0), strict=True):  # a database's subset
            torch.testing.assert_close(got["scores"], many[k]["scores"])
        assert len(many) == len(maps)
        for g, got in zip(maps, many, strict=True):
            one = al.match(frame, g, allocator)
            assert got["scores"].shape == (5, g.num_nodes + 1)
            torch.testing.assert_close(got["scores"], one["scores"], atol=1e-5, rtol=0)
            assert got["matches0"].tolist() == one["matches0"].tolist()
    assert al.match_many(frame, []) == []
