"""Point clouds beside scene graphs: the reader (formats, hostile files), node
assignment, and `sga.align --cloud-a/--cloud-b` on partial rescans."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from sga.data.errors import DataError
from sga.data.io import read_cloud
from sga.data.scene_graph import SceneGraph
from sga.geometry.cloud_pose import assign_to_nodes
from sga.metrics.registration import rre_deg, rte_m


def test_read_cloud_formats(tmp_path):
    rng = np.random.default_rng(0)
    xyz = rng.uniform(0, 2, (50, 3))
    np.save(tmp_path / "a.npy", xyz)
    got, ids = read_cloud(tmp_path / "a.npy")
    np.testing.assert_array_equal(got, xyz)
    assert ids is None
    col = np.repeat([0, 3, 7, 3, 0], 10)
    np.save(tmp_path / "b.npy", np.c_[xyz, col].astype(np.float32))
    got, ids = read_cloud(tmp_path / "b.npy")
    np.testing.assert_allclose(got, xyz, atol=1e-6)
    assert list(ids[::10]) == ["", "3", "7", "3", ""]
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    for suffix in (".ply", ".pcd"):
        o3d.io.write_point_cloud(str(tmp_path / f"c{suffix}"), pcd)
        got, ids = read_cloud(tmp_path / f"c{suffix}")
        np.testing.assert_allclose(got, xyz, atol=1e-5)
        assert ids is None


@pytest.mark.parametrize(
    ("make", "msg"),
    [
        (lambda p: np.save(p, np.zeros((5, 2))), r"\[P, 3\] or \[P, 4\]"),
        (lambda p: np.save(p, np.array([[0, 0, np.nan]] * 4)), "non-finite"),
        (lambda p: np.save(p, np.c_[np.zeros((4, 3)), [1.5] * 4]), "integer node"),
        (lambda p: np.save(p, np.zeros((2, 3))), "at least 3"),
        (
            lambda p: np.save(p, np.array([{"a": 1}] * 4)),
            "cannot read|numeric",
        ),
        (lambda p: p.write_bytes(b"\x93NUMPY garbage"), "not a .npy array"),
    ],
)
def test_bad_npy_clouds_are_data_errors_naming_the_file(tmp_path, make, msg):
    p = tmp_path / "bad.npy"
    make(p)
    with pytest.raises(DataError, match=msg) as e:
        read_cloud(p)
    assert str(p) in str(e.value)


def test_unknown_suffix_and_missing_file(tmp_path):
    with pytest.raises(DataError, match="unknown cloud format"):
        read_cloud(tmp_path / "x.xyz")
    with pytest.raises(DataError, match="not found"):
        read_cloud(tmp_path / "x.npy")


def test_points_go_to_the_nearest_node_whose_box_holds_them():
    g = SceneGraph(
        ids=["a", "b"],
        names=["chair", "table"],
        pos=np.array([[0.0, 0, 0], [2.0, 0, 0]]),
        size=np.array([[1.0, 1, 1], [2.0, 2, 2]]),  # half diagonals 0.87, 1.73
    )
    xyz = np.array([[0.5, 0, 0], [1.2, 0, 0], [0.0, 0.95, 0], [5.0, 0, 0]])
    assert list(assign_to_nodes(xyz, g)) == ["a", "b", "", ""]


@pytest.fixture(scope="module")
def rescan(shared_scan):
    from sga.geometry.partial import rescan_pair

    scan, names = shared_scan
    return rescan_pair(scan.xyz, scan.instance_ids, names, seed=1, trial=0)


def test_align_cli_with_clouds_refines_the_pose(rescan, tmp_path):
    """The partial rescan pair through the command line, clouds as .npy with
    node ids (A) and as .ply without (B): the refined pose is within 2 deg /
    0.1 m (bench/bench_partial.py --clouds: 60 trials)."""
    import open3d as o3d

    from sga.align import main
    from sga.data.io import write_topology_map

    a, b = tmp_path / "A.json", tmp_path / "B.json"
    write_topology_map(rescan.graph0, a)
    write_topology_map(rescan.graph1, b)
    ids0 = np.array([int(i) for i in rescan.ids0])
    np.save(tmp_path / "A.npy", np.c_[rescan.points0, ids0])
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(rescan.points1))
    o3d.io.write_point_cloud(str(tmp_path / "B.ply"), pcd)
    out = tmp_path / "r.json"
    argv = [str(a), str(b), "--out", str(out), "--gt-by-id"]
    argv += ["--cloud-a", str(tmp_path / "A.npy"), "--cloud-b", str(tmp_path / "B.ply")]
    assert main(argv) == 0
    doc = json.loads(out.read_text())
    T = np.asarray(doc["transform_b_from_a"])
    assert rre_deg(T, rescan.T_true) < 2.0 and rte_m(T, rescan.T_true) < 0.1
    cr = doc["cloud_registration"]
    assert 0 < cr["fitness"] <= 1 and cr["inlier_rmse"] < 0.1
    assert len(cr["candidates"]) >= 4  # ICP from the graph pose + 3 RANSAC seeds
    assert doc["metrics"]["f1"] >= doc["model_metrics"]["f1"]
    assert {m["verification"] for m in doc["matches"]} <= {
        "verified",
        "kept",
        "reassociated",
        "unverified",
    }
    with pytest.raises(SystemExit):  # one cloud alone is a usage error
        main([str(a), str(b), "--out", str(out), "--cloud-a", str(tmp_path / "A.npy")])


def test_graphs_without_visual_features_align_zero_shot(rescan):
    """Labels and boxes only (no VL features): text cosine + geometry still
    verify, and the matches are far better than chance."""
    from dataclasses import replace

    from sga.pipelines.align_graphs import align
    from sga.pipelines.align_report import metrics

    g0 = replace(rescan.graph0, vl=None)
    g1 = replace(rescan.graph1, vl=None)
    r = align(g0, g1)
    assert r.verified
    assert metrics(r.matches0, rescan.matches0)["f1"] >= 0.6
    assert (
        metrics(r.matches0, rescan.matches0)["f1"]
        >= metrics(r.model_matches0, rescan.matches0)["f1"]
    )


def _two_objects_and_a_floor(rng):
    """Cloud B: a floor and two boxes ("c", "t"); cloud A: a crop of B (its
    floor and box "c"), so that a floor-on-floor pose fits A's floor well."""
    floor = np.c_[rng.uniform(0, 6, (4000, 2)), np.zeros(4000)]
    box_c = rng.uniform([1, 1, 0], [1.5, 1.5, 0.8], (600, 3))
    box_t = rng.uniform([4, 4, 0], [5, 4.6, 0.7], (600, 3))
    xyz1 = np.concatenate([floor, box_c, box_t])
    ids1 = np.array([""] * 4000 + ["c"] * 600 + ["t"] * 600)
    crop = xyz1[:, 0] < 3
    return xyz1[crop], ids1[crop], xyz1, ids1


def _fake_candidates(monkeypatch, candidates):
    """refine_pose's registrations replaced by fixed candidates (T, fitness)."""
    from sga.geometry import cloud_pose
    from sga.geometry.registration import Registration

    regs = [Registration(T, f, 0.02, 0.0, m) for m, T, f in candidates]
    monkeypatch.setattr(cloud_pose, "refine_icp", lambda *a, **k: regs[0])
    rest = itertools.cycle(regs[1:])
    monkeypatch.setattr(
        cloud_pose, "register_with_instances", lambda *a, **k: next(rest)
    )


def test_cloud_pose_is_chosen_by_the_matched_instances_not_whole_cloud_fitness(
    monkeypatch,
):
    """A wrong candidate (A's box moved onto the floor, 3 m off) has the higher
    whole-cloud fitness, as under partial overlap; the matched instance's
    support and the verified match's centre choose the right one."""
    from sga.geometry.cloud_pose import refine_pose

    xyz0, ids0, xyz1, ids1 = _two_objects_and_a_floor(np.random.default_rng(0))
    wrong = np.eye(4)
    wrong[:3, 3] = [3.0, 0, 0]
    _fake_candidates(
        monkeypatch, [("icp", wrong, 0.9), ("one2one_fpfh", np.eye(4), 0.8)]
    )
    anchors = (
        np.array([[1.25, 1.25, 0.4]]),
        np.array([[1.25, 1.25, 0.4]]),
        np.array([0.3]),
    )
    for a in (anchors, None):  # with the verified match, and by support alone
        r = refine_pose(xyz0, ids0, xyz1, ids1, [("c", "c")], np.eye(4), anchors=a)
        assert r.method == "one2one_fpfh"
        np.testing.assert_array_equal(r.transformation, np.eye(4))
        by = {c["method"]: c for c in r.candidates}
        assert by["one2one_fpfh"]["instance_support"] > 0.95
        assert by["icp"]["instance_support"] == 0.0


def test_a_cloud_pose_that_overrules_the_verified_matches_is_flagged(monkeypatch):
    """The matched instance's points support a pose that keeps none of the
    verified matches (their own pose was wrong): it wins, flagged."""
    from sga.geometry.cloud_pose import refine_pose

    xyz0, ids0, xyz1, ids1 = _two_objects_and_a_floor(np.random.default_rng(1))
    graph_T = np.eye(4)
    graph_T[:3, 3] = [0.0, 2.0, 0]  # the nodes' (wrong) pose
    _fake_candidates(
        monkeypatch, [("icp", graph_T, 0.9), ("one2one_fpfh", np.eye(4), 0.7)]
    )
    c = np.array([[1.25, 1.25, 0.4], [4.5, 4.3, 0.35]])
    anchors = (c, c + [0.0, 2.0, 0], np.full(2, 0.3))  # consistent with graph_T
    r = refine_pose(xyz0, ids0, xyz1, ids1, [("c", "c")], graph_T, anchors=anchors)
    assert r.method == "one2one_fpfh" and r.overrules_matches
    np.testing.assert_array_equal(r.transformation, np.eye(4))
    assert [c["agreement"] for c in r.candidates][:2] == [2, 0]
    r = refine_pose(xyz0, ids0, xyz1, ids1, [("c", "c")], graph_T, anchors=None)
    assert not r.overrules_matches  # nothing to agree with


def test_half_room_frame_against_the_whole_map_with_clouds(shared_scan):
    """A half-room crop, objects partly seen, against the whole scan, any motion:
    the cloud pose is within 5 deg / 0.3 m and agrees with the verified matches
    (bench/bench_partial.py --crop half: 60 trials)."""
    from sga.geometry.partial import rescan_pair
    from sga.pipelines.align_graphs import align

    scan, names = shared_scan
    pair = rescan_pair(scan.xyz, scan.instance_ids, names, seed=0, trial=3, crop=0.5)
    assert pair.graph0.num_nodes < pair.graph1.num_nodes
    r = align(
        pair.graph0,
        pair.graph1,
        cloud0=(pair.points0, None),
        cloud1=(pair.points1, None),
    )
    assert rre_deg(r.transformation, pair.T_true) < 5.0
    assert rte_m(r.transformation, pair.T_true) < 0.3
    cr = r.info["cloud_registration"]
    assert not cr["overrules_matches"]
    won = max(cr["candidates"], key=lambda c: c["instance_support"])
    assert won["instance_support"] > 0.5 and won["agreement"] >= 0.5 * r.num_inliers


def test_a_cloud_pose_that_overrules_the_matches_is_said_so():
    from sga.data.io.json_files import json_safe
    from sga.pipelines.align_report import summary_line

    doc = {"num_matches": 5, "num_nodes_a": 6, "num_inliers": 5}
    doc |= {"num_candidates": 9, "place": "same"}
    doc["cloud_registration"] = {"method": "icp", "fitness": 0.8}
    assert "verified matches" not in summary_line(doc)
    doc["cloud_registration"]["overrules_matches"] = True
    assert "another pose than the verified matches" in summary_line(json_safe(doc))
