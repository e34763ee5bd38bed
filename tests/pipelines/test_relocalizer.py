"""The relocaliser: places, the frame and the window, the odometry gate, bounded
memory, and `python -m sga.relocalize` on JSONL from stdin and a folder."""

from __future__ import annotations

import io
import json
import warnings

import numpy as np
import pytest

from sga import Relocalizer
from sga.data.errors import DataWarning
from sga.data.io import read_scene_graph, topology_map_doc, write_topology_map
from sga.geometry.rigid import random_yaw_motion
from sga.pipelines.relocalizer import BOUND_90, BOUND_SCALE, pose_gap
from sga.relocalize import main

MP = "mpcat40_label_space.yaml"
DSG = "x8F5xyUWy9e_0_gt_partial_dsg_1447.json"
RZ90 = np.array([[0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], float)


@pytest.fixture(scope="module")
def robot(hydra):
    """The MP3D house's annotation, the other apartment, and Hydra's DSG."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataWarning)
        house = read_scene_graph(hydra / "x8F5xyUWy9e.house", hydra / MP)
        apt = read_scene_graph(
            hydra / "apartment_igx_dsg.json",
            hydra / "uhumans2_apartment_label_space.yaml",
        )
        dsg = read_scene_graph(hydra / DSG, hydra / MP)
    return house, apt, dsg


def test_a_frame_is_placed_in_the_right_map_with_its_pose(robot):
    house, apt, dsg = robot
    reloc = Relocalizer([apt, house], ["apartment", "house"])
    M = random_yaw_motion(np.random.default_rng(1))
    out = reloc.localize(dsg.transform(M), name="f0")
    truth = RZ90 @ np.linalg.inv(M)  # map <- frame
    assert "house" in dict(out.places) and out.map == "house"
    assert out.accepted and out.same_place is True and out.source == "frame"
    deg, m = pose_gap(out.T_map_from_frame, truth)
    assert deg < 2.0 and m < 0.3
    assert out.covariance.shape == (6, 6)
    assert np.all(np.linalg.eigvalsh(out.covariance) >= -1e-12)
    assert out.rotation_bound_deg > 0 and out.translation_bound_m > 0
    assert set(out.latency_ms) >= {"places", "frame", "total"}
    doc = json.loads(json.dumps(out.to_json()))  # plain JSON
    assert doc["frame"] == "f0" and len(doc["matches"]) == len(out.matches) > 20


def test_the_odometry_gate_rejects_a_jump_and_re_anchors(robot):
    house, apt, dsg = robot
    reloc = Relocalizer([apt, house], ["apartment", "house"])
    still = np.eye(4)
    assert reloc.localize(dsg).accepted
    lie = np.eye(4)
    lie[:3, 3] = [2.0, 0.0, 0.0]  # the odometry says 2 m, the robot stood still
    out = reloc.localize(dsg, odom=lie)
    assert not out.accepted and "from the odometry's prediction" in out.rejected
    assert out.source == "odometry"  # the predicted pose, not the answer's
    out = reloc.localize(dsg, odom=still)  # agrees with the rejected answer
    assert out.accepted and out.rejected.startswith("re-anchored")


def test_small_frames_are_placed_through_the_window(robot):
    house, apt, dsg = robot
    reloc = Relocalizer([apt, house], ["apartment", "house"], window=8)
    rng = np.random.default_rng(3)
    parts = np.array_split(rng.permutation(dsg.num_nodes), 16)  # ~4 objects each
    answers = []
    for k, idx in enumerate(parts[:10]):
        frame = dsg.subgraph(idx.tolist())
        answers.append(reloc.localize(frame, odom=None if k == 0 else np.eye(4)))
    assert len(reloc._frames) == 8  # bounded by the window
    window = [a for a in answers if a.source == "window"]
    assert window and all(a.map == "house" for a in window if a.accepted)
    last = answers[-1]
    assert last.accepted
    deg, m = pose_gap(last.T_map_from_frame, RZ90)
    assert deg < 5.0 and m < 0.5
    # a window's bound is widened by its calibrated scale (the drift it carries)
    for a in answers:
        if a.rotation_std_deg is not None:
            scale = BOUND_SCALE[a.source] * BOUND_90
            assert a.rotation_bound_deg == pytest.approx(scale * a.rotation_std_deg)
            assert a.translation_bound_m == pytest.approx(scale * a.translation_std_m)
    assert BOUND_SCALE["window"] > BOUND_SCALE["frame"] >= 1.0


def test_the_command_reads_jsonl_from_stdin_and_a_folder(
    robot, tmp_path, monkeypatch, capsys
):
    house, apt, dsg = robot
    maps = tmp_path / "maps"
    maps.mkdir()
    write_topology_map(house, maps / "house.json")
    write_topology_map(apt, maps / "apartment.json")
    lines = []
    for k in range(3):
        doc = topology_map_doc(dsg)
        if k:
            doc["odom"] = np.eye(4).tolist()
        doc["t"] = 0.1 * k
        lines.append(json.dumps(doc))
    stdin = io.TextIOWrapper(io.BytesIO(("\n".join(lines) + "\n").encode()))
    monkeypatch.setattr("sys.stdin", stdin)
    assert main(["--map", str(maps), "--frames", "-"]) == 0
    answers = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [a["frame"] for a in answers] == ["0", "1", "2"]
    assert all(a["map"] == "house" and a["accepted"] for a in answers)
    assert answers[2]["t"] == pytest.approx(0.2)
    folder = tmp_path / "frames"
    folder.mkdir()
    write_topology_map(dsg, folder / "000.json")
    out = tmp_path / "answers.jsonl"
    assert main(["--map", str(maps), "--frames", str(folder), "--out", str(out)]) == 0
    assert json.loads(out.read_text().splitlines()[0])["frame"] == "000"
    args = ["--map", str(maps), "--frames", str(folder), "--out", str(out)]
    with pytest.raises(SystemExit) as e:  # the earlier answers are kept
        main(args)
    assert e.value.code == 2 and "--append" in capsys.readouterr().err
    assert main([*args, "--append"]) == 0
    assert [json.loads(x)["frame"] for x in out.read_text().splitlines()] == [
        "000",
        "000",
    ]


def test_a_bad_line_names_the_line_and_field(robot, tmp_path, monkeypatch, capsys):
    house, _, dsg = robot
    write_topology_map(house, tmp_path / "house.json")
    doc = topology_map_doc(dsg)
    doc["odom"] = [[1, 0, 0], [0, 1, 0]]
    text = json.dumps(topology_map_doc(dsg)) + "\n" + json.dumps(doc) + "\n"
    monkeypatch.setattr("sys.stdin", io.TextIOWrapper(io.BytesIO(text.encode())))
    with pytest.raises(SystemExit) as e:
        main(["--map", str(tmp_path / "house.json"), "--frames", "-"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "stdin line 2" in err and "'odom'" in err


def test_a_folder_of_spark_dsg_frames_is_read_with_the_label_space(
    hydra, tmp_path, capsys
):
    """A robot's frames from a folder get the same reading options as the maps:
    without them the Hydra frame's objects would be 'label <id>'."""
    folder = tmp_path / "frames"
    folder.mkdir()
    (folder / "apartment.json").write_bytes((hydra / "apartment_dsg.json").read_bytes())
    args = ["--map", str(hydra / "apartment_igx_dsg.json"), "--frames", str(folder)]
    args += ["--labelspace", str(hydra / "uhumans2_apartment_label_space.yaml")]
    assert main(args) == 0
    captured = capsys.readouterr()
    assert "no label space names" not in captured.err
    answer = json.loads(captured.out.splitlines()[0])
    assert answer["frame"] == "apartment" and answer["map"] == "apartment_igx_dsg"
    assert answer["num_consistent"] >= 5
