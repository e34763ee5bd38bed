"""`python -m sga.evaluate_registration` on a mini ScanNet-SG built from the
shared scans."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sga.evaluate_registration import main
from sga.geometry.registration import GT_SOURCE, evaluate_registration
from sga.pipelines.registration_eval import (
    instance_pairs,
    load_pairs,
    matching_quality,
    random_rigid,
    rescan_registration_pair,
    run,
    summarize,
)
from sga.report.tables import registration_markdown as markdown

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "scannet"
METHODS = ["cropped_fpfh", "one2one_fpfh"]


@pytest.fixture
def built(shared_build: Path) -> Path:
    """`python -m sga.build` output of the two shared scans and three frames."""
    return shared_build


def test_build_writes_frame_poses_and_clouds(built: Path) -> None:
    from sga.data.io import read_topology_map
    from sga.geometry.frames import load_posed_frames

    fr, _ = load_posed_frames(DATA / "posed_images" / "scannet_infos.pkl")
    poses = {f.frame_id: f.cam_to_world for f in fr}
    frames = sorted((built / "frames" / "scene0000_00").iterdir())
    assert [f.name for f in frames] == ["00000", "00011", "00102"]
    for f in frames:
        g = read_topology_map(f / "topology_map.json")
        z = np.load(f / "instance_clouds.npz")
        assert list(z.files) == g.ids
        assert np.array_equal(np.load(f / "cam_to_world.npy"), poses[f.name])


def test_ground_truth_maps_source_onto_target(built: Path) -> None:
    from sga.data.io import read_topology_map

    pairs, skipped = load_pairs(built, "training", seed=1)
    assert skipped == []
    assert sorted(q.group for q in pairs) == ["cross"] * 3 + ["self"] * 3 + ["subscan"]
    scale = json.loads((built / "meta_data" / "meta_data.json").read_text())["scale"]
    for q in pairs:
        # node order of the pickle = node order of the topology maps
        sub = f"frames/{q.scene0}/{q.frame_id}" if q.frame_id else f"scans/{q.scene0}"
        g0 = read_topology_map(built / sub / "topology_map.json")
        off = g0.pos.numpy() - q.sample["keypoints0"] * scale
        assert np.abs(off - off[0]).max() < 1e-3
        # ground truth aligns the (moved) source with the target
        ev = evaluate_registration(q.source.xyz, q.target.xyz, q.T_gt, (0.05,))
        assert ev[0.05]["fitness"] >= (0.6 if q.group == "subscan" else 0.8), q.name
        if q.group == "subscan":  # perturbed: the identity is far off
            assert not np.allclose(q.perturbation, np.eye(4))
            ev0 = evaluate_registration(q.source.xyz, q.target.xyz, np.eye(4), (0.05,))
            assert ev0[0.05]["fitness"] < 0.2
        else:
            assert np.allclose(q.perturbation, np.eye(4))


def test_subscans_of_the_shared_scan_register_with_their_instance_pairs(shared_scan):
    """Two partial subscans of the real scan (crops, viewpoints, dropouts) as an
    S2S registration pair: the ground truth overlays them, and one2one FPFH on the
    ground-truth instance pairs recovers the random motion."""
    from sga.geometry.partial import rescan_pair

    scan, names = shared_scan
    rp = rescan_pair(scan.xyz, scan.instance_ids, names, seed=0, trial=0)
    q = rescan_registration_pair(rp, "subscan/s0/0")
    assert q.group == "subscan" and q.scene_graphs() == (rp.graph0, rp.graph1)
    for c, g in ((q.source, rp.graph0), (q.target, rp.graph1)):
        assert set(g.ids) <= set(c.instance_ids.tolist()) and c.ids == list(g.ids)
    on = evaluate_registration(q.source.xyz, q.target.xyz, q.T_gt, (0.05,))[0.05]
    off = evaluate_registration(q.source.xyz, q.target.xyz, np.eye(4), (0.05,))[0.05]
    assert on["fitness"] > 0.2 > off["fitness"]
    (gt_match, reg) = run([q], {}, methods=["one2one_fpfh"])
    assert gt_match["precision"] == gt_match["recall"] == 1.0
    assert reg["instance_pairs"] == int((q.matches0 >= 0).sum()) >= 10
    assert reg["rre_deg"] < 2.0 and reg["rte_m"] < 0.1, reg


@pytest.mark.slow  # 110 s on two cores
def test_cli_writes_tables_and_gt_cropped_fpfh_succeeds(built: Path, tmp_path) -> None:
    out = tmp_path / "reg"
    argv = ["--data", str(built), "--split", "training", "--out", str(out)]
    argv += ["--groups", "subscan", "self", "--max-pairs", "1", "--voxel", "0.05"]
    argv += ["--methods", *METHODS, "--baseline", "vlm_bert", "--seed", "0"]
    doc = main(argv)
    assert json.loads((out / "registration.json").read_text()) == doc
    md = (out / "registration.md").read_text()
    assert "## S2S" in md and "## F2S self" in md
    rows = {
        f"{s} + {m}"
        for s in ("GT pairs", "vlm_bert")
        for m in ("Cropped FPFH", "One2One FPFH")
    }
    for g, n in (("subscan", 1), ("self", 1)):
        s = doc["groups"][g]
        assert s["n_pairs"] == n and set(s["rows"]) == rows
        for v in s["rows"].values():
            assert v["n"] == n and 0.0 <= v["sr@2m_15deg"] <= 1.0
        assert s["matching"][GT_SOURCE]["precision"] == 1.0
        assert 0.0 <= s["matching"]["vlm_bert"]["precision"] <= 1.0
    # seed 0 moves the S2S source by 6 deg and 1.3 m (identity fails at 1 m);
    # at 140 deg FPFH + RANSAC on the whole-room crop fails for 2 of 3 seeds
    (P,) = [q["perturbation"] for q in doc["pairs"] if q["name"][:8] == "subscan/"]
    assert np.linalg.norm(np.asarray(P)[:3, 3]) > 1.0
    gt = doc["groups"]["subscan"]["rows"]["GT pairs + Cropped FPFH"]
    assert gt["sr@2m_15deg"] == 1.0 and gt["failed"] == 0
    assert gt["rre@2m_15deg"] < 15.0 and gt["rte@2m_15deg"] < 2.0
    assert "*GT pairs + Cropped FPFH (upper bound)*" in md
    assert len(doc["records"]) == 2 * 2 * (1 + len(METHODS))
    assert doc["num_skipped"] == 0 and len(doc["pairs"]) == 2


@pytest.mark.slow  # 17 s on two cores
def test_checkpoint_source_and_no_pairs_are_counted_not_crashes(
    built: Path, tmp_path, tiny_checkpoint
) -> None:
    ckpt = tiny_checkpoint()
    out = tmp_path / "reg"
    doc = main(
        ["--data", str(built), "--out", str(out), "--groups", "self"]
        + ["--max-pairs", "1", "--methods", "one2one_fpfh", "--ckpt", str(ckpt)]
        + ["--allocator", "mnn", "--name", "Ours tiny"]
    )
    rows = doc["groups"]["self"]["rows"]
    assert set(rows) == {"GT pairs + One2One FPFH", "Ours tiny + MNN + One2One FPFH"}
    # a source that predicts nothing: a counted failure with the reason
    pairs, _ = load_pairs(built, groups=["self"], max_pairs=1)
    recs = run(
        pairs,
        {"none": lambda q: np.full(len(q.matches0), -1)},
        ["cropped_fpfh", "one2one_fpfh"],
    )
    none = [r for r in recs if r["source"] == "none" and r["method"]]
    assert len(none) == 2
    assert all(r["failed"] and r["instance_pairs"] == 0 for r in none)
    summ = summarize(recs, {q.name: q.T_gt for q in pairs})["self"]["rows"]
    for m in ("Cropped FPFH", "One2One FPFH"):
        v = summ[f"none + {m}"]
        assert v["failed"] == 1 and v["sr@2m_15deg"] == 0.0


def test_a_name_per_checkpoint_or_none(tmp_path, capsys) -> None:
    argv = ["--subscans-of", str(tmp_path), "--out", str(tmp_path / "o")]
    with pytest.raises(SystemExit) as e:
        main([*argv, "--ckpt", "a.ckpt", "b.ckpt", "--name", "A"])
    assert e.value.code == 2 and "1 --name for 2 --ckpt" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:  # no scan folder: a DataError, exit 2
        main(argv)
    assert (
        e.value.code == 2 and "no sceneXXXX_YY scan folder" in capsys.readouterr().err
    )


def _rec(src: str, pair: str, rre: float | None, failed: str | None = None) -> dict:
    """A hand-made run record: a rotation of `rre` degrees about z, or a failure."""
    T = None
    if rre is not None:
        T = np.eye(4)
        c, s = np.cos(np.radians(rre)), np.sin(np.radians(rre))
        T[:2, :2] = [[c, -s], [s, c]]
    return {
        "pair": pair,
        "group": "subscan",
        "source": src,
        "method": "cropped_fpfh",
        "instance_pairs": 3,
        "failed": failed,
        "time_s": 1.0,
        "T_est": None if T is None else T.tolist(),
    }


def test_summary_counts_failures_in_the_rate_and_bolds_the_best() -> None:
    gt = {p: np.eye(4) for p in ("a", "b", "c", "d")}
    recs = [
        _rec("x", "a", 1.0),  # success at every threshold
        _rec("x", "b", 8.0),  # success at 10 and 15 degrees
        _rec("x", "c", 40.0),  # a wrong estimate
        _rec("x", "d", None, failed="no matched instance with points"),
        _rec("y", "a", 3.0),
        _rec("y", "b", 3.0),
        _rec("y", "c", 3.0),
        _rec("y", "d", 3.0),
        _rec(GT_SOURCE, "a", 0.0),
    ]
    rows = summarize(recs, gt)["subscan"]["rows"]
    x, y = rows["x + Cropped FPFH"], rows["y + Cropped FPFH"]
    assert x["n"] == 4 and x["failed"] == 1
    assert x["sr@0.5m_5deg"] == pytest.approx(0.25)
    assert x["sr@1m_10deg"] == pytest.approx(0.5)
    assert x["rre@1m_10deg"] == pytest.approx(4.5, abs=1e-6)
    assert y["sr@0.5m_5deg"] == 1.0 and y["rre@0.5m_5deg"] == pytest.approx(3.0)
    md = markdown({"subscan": {"n_pairs": 4, "rows": rows, "matching": {}}})
    line = {ln.split(" | ")[0]: ln for ln in md.splitlines() if ln.startswith("| ")}
    assert "| **1.000** |" in line["| y + Cropped FPFH"]
    assert "**" not in line["| *GT pairs + Cropped FPFH (upper bound)*"]
    # 1 deg of x beats 3 deg of y at the tightest threshold, y wins the rate
    assert "| **1.00** |" in line["| x + Cropped FPFH"]


def test_helpers_on_hand_made_inputs() -> None:
    m = np.array([1, -1, 0])
    assert instance_pairs(m, ["a", "b", "c"], ["u", "v"]) == [("a", "v"), ("c", "u")]
    q = matching_quality(np.array([1, 0, -1, 2]), np.array([1, 1, 0, -1]))
    assert q["precision"] == pytest.approx(1 / 3) and q["recall"] == pytest.approx(
        1 / 3
    )
    empty = matching_quality(np.array([-1, -1]), np.array([-1, -1]))
    assert empty["precision"] == empty["recall"] == 1.0  # as sga.metrics: 1 if empty
    T = random_rigid(np.random.default_rng(1), 30.0, 2.0)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))
    assert np.linalg.norm(T[:3, 3]) <= 2.0
    ang = np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1)))
    assert ang <= 30.0
