"""Dataset statistics: hand-made values, the real graph and the real pickle layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sga.data.stats import (
    PAPER,
    cosine_f1,
    dataset_stats,
    edge_statistics,
    find_pickles,
    many_to_one_ratio,
    pair_stats,
    real_graph_stats,
    to_markdown,
    vl_cosine_stats,
)


def test_vl_cosine_stats_hand_made():
    s = np.sqrt(0.5)
    vl = np.array([[1.0, 0, 0], [s, s, 0], [0, 0, 2.0]])  # cos: 0.7071, 0, 0
    st = vl_cosine_stats([(vl, ["a", "a", "b"])])
    assert st["same_mean"] == pytest.approx(s)
    assert st["n_same"] == 1 and st["n_diff"] == 2
    assert st["diff_mean"] == pytest.approx(0.0, abs=1e-12)
    # pooled over graphs: no pairs across graphs
    st2 = vl_cosine_stats([(vl, ["a", "a", "b"]), (vl[:2], ["a", "b"])])
    assert st2["n_same"] == 1 and st2["n_diff"] == 3
    assert st2["diff_mean"] == pytest.approx(s / 3)
    assert np.isnan(vl_cosine_stats([(vl[:1], ["a"])])["same_mean"])


def test_many_to_one_ratio_hand_made():
    # matched nodes: 0,0,2 | 1 -> two of four share a target
    assert many_to_one_ratio([np.array([0, 0, 2, -1]), np.array([1])]) == 50.0
    assert many_to_one_ratio([np.array([-1, -1])]) != many_to_one_ratio([])  # nan
    assert many_to_one_ratio([np.array([3, 1, 2])]) == 0.0


def test_cosine_f1_hand_made():
    d1 = np.eye(3)
    d0 = np.array([[1.0, 0.1, 0], [0, 0.2, 1.0], [0.6, 0.8, 0]])
    # best: 0 (0.995), 2 (0.98), 1 (0.8); truth 0, 1, -1
    s = {"descriptors0": d0, "descriptors1": d1, "matches0": np.array([0, 1, -1])}
    f1 = cosine_f1([s], [0.5, 0.9, 0.999])
    # 0.5: TP=1 (node 0), FP=2 (nodes 1, 2), FN=0 -> P=1/3, R=1
    assert f1[0] == pytest.approx(2 * (1 / 3) * 1 / (1 / 3 + 1))
    # 0.9: TP=1, FP=1 (node 1 -> 2), FN=0 -> P=1/2, R=1
    assert f1[1] == pytest.approx(2 / 3)
    # 0.999: nothing predicted -> P = 1, R = 0, F1 = 0
    assert f1[2] == 0.0
    empty = {"descriptors0": d0[:1], "descriptors1": d1, "matches0": np.array([-1])}
    # nothing to find, nothing claimed: left out by default, 1 or 0 on request
    assert np.isnan(cosine_f1([empty], [0.9999])[0])
    assert cosine_f1([empty], [0.9999], empty="one")[0] == 1.0
    assert cosine_f1([empty], [0.9999], empty="zero")[0] == 0.0
    both = cosine_f1([s, empty], [0.9, 0.9999])  # the empty sample counts at 0.9
    assert both[0] == pytest.approx((2 / 3 + 0.0) / 2) and both[1] == 0.0


def test_cosine_f1_matches_sga_metrics():
    torch = pytest.importorskip("torch")
    metrics = pytest.importorskip("sga.metrics.matching")
    rng = np.random.default_rng(0)
    samples, preds, gts = [], [], []
    for _ in range(20):
        d0, d1 = rng.standard_normal((5, 8)), rng.standard_normal((7, 8))
        g = rng.integers(-1, 7, 5)
        samples.append({"descriptors0": d0, "descriptors1": d1, "matches0": g})
        c = (d0 / np.linalg.norm(d0, axis=1, keepdims=True)) @ (
            d1 / np.linalg.norm(d1, axis=1, keepdims=True)
        ).T
        preds.append(np.where(c.max(1) > 0.3, c.argmax(1), -1))
        gts.append(g)
    ref = metrics.matching_metrics_per_sample(
        torch.tensor(np.array(preds)), torch.tensor(np.array(gts))
    )["f1"]
    assert cosine_f1(samples, [0.3])[0] == pytest.approx(float(ref.mean()))


def test_pair_stats_overlap_histogram():
    s = [
        {
            "keypoints0": np.zeros((2, 3)),
            "keypoints1": np.zeros((4, 3)),
            "descriptors0": np.eye(2, 4),
            "descriptors1": np.eye(4),
            "matches0": np.array([0, -1]),
            "overlap_ratio": r,
        }
        for r in (0.05, 0.55, 1.0)
    ]
    st = pair_stats(s)
    assert st["pairs"] == 3 and st["n0"] == (2.0, 2, 2) and st["n1"] == (4.0, 4, 4)
    assert st["overlap_hist"] == [1, 0, 0, 0, 0, 1, 0, 0, 0, 1]
    assert st["matched_frac0"] == 0.5
    assert st["match_cos"][0] == pytest.approx(1.0)


def test_real_graph_feature_statistics(real_topology_map: Path):
    st = real_graph_stats(real_topology_map)
    assert st["same_mean"] == pytest.approx(PAPER["vl_same"][0], abs=1e-3)
    assert st["same_std"] == pytest.approx(PAPER["vl_same"][1], abs=1e-3)
    assert st["diff_mean"] == pytest.approx(PAPER["vl_diff"][0], abs=1e-3)
    assert st["diff_std"] == pytest.approx(PAPER["vl_diff"][1], abs=1e-3)
    assert st["n_same"] == 41


def test_edge_statistics_hand_made():
    # a line: 0 - 1 - 2.5 - 10 m; edges = every pair closer than 2 m
    pos = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.5, 0, 0], [10.0, 0, 0]])
    edges = np.array([[0, 1, 1, 2], [1, 0, 2, 1]])  # both directions, read once
    st = edge_statistics(pos, edges, radii=(2.0, 3.0), ks=(1, 2))
    assert st["nodes"] == 4 and st["edges"] == 2
    assert st["length"] == {"median": 1.25, "max": 1.5}
    assert st["degree"] == {"mean": 1.0, "min": 0, "max": 2}
    assert st["radius"]["2"] == {
        "pairs": 2,
        "share_that_are_edges": 1.0,
        "edges_longer": 0,
    }
    assert st["radius"]["3"]["pairs"] == 3  # 0-2.5 too
    assert st["radius"]["3"]["share_that_are_edges"] == pytest.approx(2 / 3)
    # k=1 within 2 m: 0<-1, 1<-0, 2.5<-1: pairs (0,1), (1,2): the graph itself
    assert st["knn"]["1@2"] == {"pairs": 2, "recall": 1.0, "precision": 1.0}
    assert st["knn"]["2@3"]["pairs"] == 3
    assert st["knn"]["2@3"]["precision"] == pytest.approx(2 / 3)


def test_the_real_map_is_a_radius_graph_that_knn_4_thins(real_topology_map: Path):
    """The released map links every object pair closer than 3 m; sga's default
    kNN (k = 4) keeps about a third of its edges (README, "Graph construction")."""
    st = real_graph_stats(real_topology_map)["graph"]
    assert st["edges"] == 335 and st["nodes"] == 48
    assert st["radius"]["3"]["share_that_are_edges"] > 0.95
    assert st["radius"]["2"]["share_that_are_edges"] == 1.0
    assert st["radius"]["2"]["edges_longer"] > 100  # not a 2 m graph
    assert st["knn"]["4@3"]["recall"] < 0.4
    assert st["knn"]["16@3"]["recall"] > 0.95


def test_stats_on_the_real_flat_layout(pkl_example: Path):
    groups = find_pickles(pkl_example)
    assert set(groups) == {("all", "self"), ("all", "subscan")}
    st = dataset_stats(pkl_example)
    assert st["groups"]["all", "self"]["pairs"] == 6
    assert st["groups"]["all", "subscan"]["pairs"] == 3
    assert st["groups"]["all", "subscan"]["overlap_mean"] == pytest.approx(0.375)
    assert st["groups"]["all", "subscan"]["m2o"] == 0.0
    md = to_markdown(st)
    assert "| all | self | 6 |" in md and "S2S node-overlap" in md


def test_cli_prints_markdown(pkl_example: Path, capsys: pytest.CaptureFixture):
    from sga.data.stats import main

    main([str(pkl_example)])
    out = capsys.readouterr().out
    assert out.startswith("# Dataset statistics") and "| paper" in out
