"""Missing modalities in pairs: dropout for training, removal for evaluation,
graphs without visual features."""

from __future__ import annotations

import pytest
import torch

from sga.data.errors import DataError
from sga.data.pair import (
    GraphPair,
    check_modality_probs,
    collate,
    drop_modalities,
    graphs_from_pair,
    remove_modalities,
    to_graph_pair,
)
from sga.data.scene_graph import SceneGraph, knn_edges


def pair(m: int, n: int, seed: int) -> GraphPair:
    g = torch.Generator().manual_seed(seed)

    def side(k: int) -> dict[str, torch.Tensor]:
        pos = torch.rand(k, 3, generator=g) * 3
        return {
            "pos": pos,
            "vl": torch.randn(k, 6, generator=g),
            "text": torch.randn(k, 4, generator=g),
            "size": torch.rand(k, 3, generator=g),
            "edge_index": knn_edges(pos, 3, None),
        }

    a, b = side(m), side(n)
    return GraphPair(
        **{f"{k}0": v for k, v in a.items()},
        **{f"{k}1": v for k, v in b.items()},
        matches0=torch.full((m,), -1),
    )


def test_dropout_drops_one_modality_per_pair_from_both_graphs_at_its_rate():
    sizes = [(1 + i % 4, 2 + i % 5) for i in range(4000)]
    batch = collate([pair(m, n, i) for i, (m, n) in enumerate(sizes)])
    drop_modalities(batch, {"vl": 0.3, "text": 0.1}, torch.Generator().manual_seed(0))
    per_pair = {}
    for key in ("vl", "text"):
        for s in "01":
            mask, owner = batch[f"{key}_mask{s}"], batch[f"pos{s}_batch"]
            dropped = torch.zeros(len(sizes), dtype=torch.bool)
            dropped[owner[~mask]] = True
            kept = torch.zeros(len(sizes), dtype=torch.bool)
            kept[owner[mask]] = True
            assert not (dropped & kept).any()  # a whole graph, never some nodes
            if s == "1":
                assert torch.equal(dropped, per_pair[key])  # both graphs alike
            per_pair[key] = dropped
    assert not (per_pair["vl"] & per_pair["text"]).any()  # at most one
    # binomial(4000, p): 4 standard deviations
    assert abs(per_pair["vl"].float().mean() - 0.3) < 4 * (0.21 / 4000) ** 0.5
    assert abs(per_pair["text"].float().mean() - 0.1) < 4 * (0.09 / 4000) ** 0.5


def test_dropout_probabilities_are_checked():
    assert check_modality_probs({"vl": 0.5}) == {"vl": 0.5}
    with pytest.raises(ValueError, match="unknown modality"):
        check_modality_probs({"size": 0.1})
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        check_modality_probs({"vl": -0.1})
    with pytest.raises(ValueError, match="sum to at most 1"):
        check_modality_probs({"vl": 0.7, "text": 0.4})


def test_removal_zeroes_the_features_and_marks_them_absent():
    batch = collate([pair(3, 4, 0), pair(2, 5, 1)])
    text = batch.text0.clone()
    remove_modalities(batch, ["vl"])
    for s in "01":
        assert not batch[f"vl{s}"].any() and not batch[f"vl_mask{s}"].any()
    assert torch.equal(batch.text0, text) and "text_mask0" not in batch
    with pytest.raises(ValueError, match="unknown modality"):
        remove_modalities(batch, ["colour"])


def graph(n: int, vl: int | None, seed: int = 0) -> SceneGraph:
    g = torch.Generator().manual_seed(seed)
    return SceneGraph(
        ids=[str(i) for i in range(n)],
        names=["chair"] * n,
        pos=torch.rand(n, 3, generator=g),
        vl=None if vl is None else torch.randn(n, vl, generator=g),
        text=torch.randn(n, 4, generator=g),
        size=torch.rand(n, 3, generator=g),
    )


@pytest.mark.parametrize("absent", [None, 0])
def test_graph_pair_of_a_graph_without_visual_features(absent):
    p = to_graph_pair(graph(3, absent), graph(4, 6, 1))
    assert p.vl0.shape == (3, 6) and not p.vl0.any() and not p.vl_mask0.any()
    assert p.vl_mask1.all() and "text_mask0" not in p
    both = to_graph_pair(graph(3, None), graph(4, None), dims={"vl": 5})
    assert both.vl1.shape == (4, 5) and not both.vl_mask1.any()
    with pytest.raises(DataError, match="neither graph has vl"):
        to_graph_pair(graph(3, None), graph(4, None))
    full = to_graph_pair(graph(3, 6), graph(4, 6, 1))
    assert "vl_mask0" not in full and "vl_mask1" not in full


def test_a_graph_without_visual_features_comes_back_without_them():
    g0, g1, _ = graphs_from_pair(to_graph_pair(graph(3, None), graph(4, 6, 1)))
    assert g0.vl is None and g1.vl.shape == (4, 6) and g0.text is not None
