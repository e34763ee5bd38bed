"""`sga.align` on the shared Hydra graphs, read directly (no converter): two runs of
one apartment (7 vs 27 objects), Hydra's partial DSG against its house's
annotation in two vocabularies, and graphs of different places."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sga.align import main
from sga.data.io import read_scene_graph
from sga.geometry.rigid import random_yaw_motion
from sga.metrics.registration import rre_deg, rte_m
from sga.pipelines.align_report import label_ground_truth, metrics

APT = "uhumans2_apartment_label_space.yaml"
MP = "mpcat40_label_space.yaml"
RZ90 = np.array([[0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], float)


def _graphs(hydra, a, b, space_a, space_b, **kw):
    import warnings

    from sga.data.errors import DataWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataWarning)
        return (
            read_scene_graph(hydra / a, hydra / space_a),
            read_scene_graph(hydra / b, hydra / space_b, **kw),
        )


def test_two_runs_of_one_apartment_align_zero_shot_under_yaw_motions(hydra, tmp_path):
    from sga.data.io import write_scene_graph

    g0, g1 = _graphs(hydra, "apartment_dsg.json", "apartment_igx_dsg.json", APT, APT)
    rng = np.random.default_rng(11)
    for trial in range(2):
        M = random_yaw_motion(rng)
        moved = tmp_path / f"a{trial}.dsg.json"
        write_scene_graph(g0.transform(M), moved)
        out = tmp_path / f"r{trial}.json"
        rc = main(
            [str(moved), str(hydra / "apartment_igx_dsg.json"), "--out", str(out),
             "--labelspace", str(hydra / APT)]
        )  # fmt: skip
        assert rc == 0
        doc = json.loads(out.read_text())
        truth = np.linalg.inv(M)  # the runs share the world frame
        pred = np.full(g0.num_nodes, -1)
        for m in doc["matches"]:
            pred[m["index_a"]] = m["index_b"]
        f1 = metrics(pred, label_ground_truth(g0, g1, np.eye(4)))["f1"]
        T = np.asarray(doc["transform_b_from_a"])
        assert f1 >= 0.6 and rre_deg(T, truth) < 5 and rte_m(T, truth) < 0.5
        assert doc["same_place"] is not False and doc["upright"]


@pytest.mark.parametrize("vocabulary", ["mpcat40", "raw"])
def test_hydra_partial_dsg_against_the_house_annotation(hydra, tmp_path, vocabulary):
    out = tmp_path / "r.json"
    dsg, house = "x8F5xyUWy9e_0_gt_partial_dsg_1447.json", "x8F5xyUWy9e.house"
    rc = main(
        [str(hydra / dsg), str(hydra / house), "--out", str(out),
         "--labelspace", str(hydra / MP), "--vocabulary", vocabulary,
         "--out-dsg", str(tmp_path / "a.json")]
    )  # fmt: skip
    assert rc == 0
    doc = json.loads(out.read_text())
    g0, g1 = _graphs(hydra, dsg, house, MP, MP, vocabulary=vocabulary)
    pred = np.full(g0.num_nodes, -1)
    for m in doc["matches"]:
        pred[m["index_a"]] = m["index_b"]
    assert metrics(pred, label_ground_truth(g0, g1, RZ90))["f1"] >= 0.85
    assert rre_deg(np.asarray(doc["transform_b_from_a"]), RZ90) <= 2.0
    assert doc["same_place"] is True and doc["place"] == "same"
    # the Spark-DSG form written back: matches in node metadata, the transform
    back = read_scene_graph(tmp_path / "a.json")
    assert back.names == g0.names
    spark = pytest.importorskip("spark_dsg", reason="spark-dsg not installed")
    G = spark.DynamicSceneGraph.load(str(tmp_path / "a.json"))
    meta = G.metadata.get()["sga_alignment"]
    assert np.allclose(meta["transform_b_from_a"], doc["transform_b_from_a"])
    matched = [
        n.attributes.metadata.get()["sga_match"]["id_b"]
        for n in G.get_layer(spark.DsgLayers.OBJECTS).nodes
        if "sga_match" in n.attributes.metadata.get()
    ]
    assert sorted(matched) == sorted(m["id_b"] for m in doc["matches"])


def test_graphs_of_different_places_are_never_the_same_place(hydra, tmp_path):
    for a, b in (
        ("apartment_igx_dsg.json", "x8F5xyUWy9e.house"),
        ("x8F5xyUWy9e_0_gt_partial_dsg_1447.json", "apartment_igx_dsg.json"),
        ("apartment_dsg.json", "x8F5xyUWy9e_0_gt_partial_dsg_1447.json"),
    ):
        out = tmp_path / "r.json"
        assert main([str(hydra / a), str(hydra / b), "--out", str(out)]) == 0
        assert json.loads(out.read_text())["same_place"] is not True, (a, b)


def test_the_text_path_matches_across_vocabularies():
    """Raw categories against mpcat40 names: each raw name's best partner."""
    import torch

    from sga.data.scene_graph import SceneGraph
    from sga.geometry.verification import MIN_SIMILARITY
    from sga.pipelines.align_candidates import (
        ZERO_SHOT_THRESHOLD,
        candidates_topk,
        with_text_dim,
        zero_shot_similarity,
    )

    raw = ["kitchen cabinet", "dining chair", "coffee table", "shelf", "tv"]
    mpcat40 = ["cabinet", "chair", "table", "shelving", "tv monitor", "sofa"]

    def graph(names):
        g = SceneGraph(ids=names, names=names, pos=torch.zeros(len(names), 3))
        return with_text_dim(g, 384)

    sim = zero_shot_similarity(graph(raw), graph(mpcat40))
    assert sim.argmax(1).tolist() == [0, 1, 2, 3, 4]
    # candidates before the pose; after it, re-association takes the others
    first = candidates_topk(sim, ZERO_SHOT_THRESHOLD, 1)
    assert {(0, 0), (1, 1)} <= {tuple(x) for x in first.tolist()}
    assert (sim.diagonal() >= MIN_SIMILARITY).all()
