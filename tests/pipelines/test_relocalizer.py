"""The relocaliser: places, the frame and the window, the odometry gate, bounded
memory, and `python -m sga.relocalize` on JSONL from stdin and a folder."""

from __future__ import annotations

import copy
import dataclasses
import io
import json
import warnings

import numpy as np
import pytest
import torch

from sga import Relocalizer
from sga.data.errors import DataError, DataWarning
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
    # once the window holds more, a small frame is placed through it alone
    assert all("frame" not in a.latency_ms for a in answers[1:])
    assert all("window" in a.latency_ms for a in answers[1:])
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


def _chair_maps(rng: np.random.Generator, n_maps: int = 4) -> list:
    """Maps of 8-12 distinct objects (256-d VL, 384-d text), spread over a room."""
    from sga.data.scene_graph import SceneGraph

    out = []
    for k in range(n_maps):
        n = int(rng.integers(8, 13))
        out.append(
            SceneGraph(
                ids=[f"o{i}" for i in range(n)],
                names=[f"object{(i + k) % 15}" for i in range(n)],
                pos=rng.uniform(0, 6, (n, 3)) * [1, 1, 0.4],
                vl=rng.standard_normal((n, 256)),
                text=rng.standard_normal((n, 384)),
                size=rng.uniform(0.3, 1.2, (n, 3)),
                meta={"source": f"m{k}"},
            )
        )
    return out


@pytest.fixture
def indexed_maps(tmp_path, retrieval_checkpoints):
    """(maps, index folder, aligner path, retrieval path): four maps written as
    topology maps and built into a scene index by ``python -m sga.index``."""
    from sga.index.cli import main as index_main

    torch.manual_seed(0)  # the untrained weights
    a, r = retrieval_checkpoints("lightglue", shared=True)
    maps = _chair_maps(np.random.default_rng(0))
    for g in maps:
        write_topology_map(
            g, tmp_path / "maps" / g.meta["source"] / "topology_map.json"
        )
    common = ["--align-ckpt", str(a), "--retrieval-ckpt", str(r)]
    index_main(
        ["build", *common, "--out", str(tmp_path / "ix"), str(tmp_path / "maps")]
    )
    return maps, tmp_path / "ix", a, r


def test_a_scene_index_is_a_map_with_the_answers_of_its_graphs(indexed_maps):
    """Over a scene index the places are its CLS search, and with every map a
    candidate the answers equal those over the same graphs in memory."""
    from sga import Aligner
    from sga.index import SceneIndex
    from sga.pipelines.retrieval_eval import load_retrieval_model, share_encoder

    maps, ix, a, r = indexed_maps
    aligner = Aligner.load(a)
    retrieval = load_retrieval_model(r).eval()
    share_encoder(aligner.model, retrieval)
    index = SceneIndex.load(ix)
    M = random_yaw_motion(np.random.default_rng(2))
    frame = maps[2].transform(M)  # the map, moved
    one = Relocalizer(index, aligner=aligner, retrieval=retrieval, places=1)
    out = one.localize(frame)
    assert out.places[0][0] == "m2"  # DGSA and the CLS are SE(3)-invariant
    assert out.places[0][1] == pytest.approx(1.0, abs=1e-3)
    # with a shortlist, the places are the CLS Top-K reranked by matching
    from sga.index import rerank

    ranked = Relocalizer(
        index, aligner=aligner, retrieval=retrieval, places=2, shortlist=4
    ).maps.candidates(frame, 2)
    data = aligner.graph_data(frame)
    res = rerank(aligner.model, data, index, "weighted", k=4, retrieval_model=retrieval,
                 params=aligner.allocators.get("mcf", {}))  # fmt: skip
    order = res["scores"].argsort(descending=True)[:2]
    assert [k for k, _ in ranked] == res["candidates"][order].tolist()
    np.testing.assert_allclose([s for _, s in ranked], res["scores"][order], rtol=1e-5)
    # the track's map stays a candidate, with its stored CLS vector's cosine
    scores = dict(one.maps.candidates(frame, 4))
    assert one.maps.candidates(frame, 1, keep=0) == [(0, pytest.approx(scores[0]))]
    # the track's map alone (also when it is the top-1): no search is run
    searched = []
    search, index.search = index.search, lambda *a: searched.append(a) or search(*a)
    assert one.maps.candidates(frame, 1, keep=2) == [(2, pytest.approx(scores[2]))]
    assert not searched
    one.maps.candidates(frame, 2, keep=2)
    assert len(searched) == 1
    reranked = Relocalizer(index, aligner=aligner, retrieval=retrieval, places=1,
                           shortlist=4).maps.candidates(frame, 1, keep=2)  # fmt: skip
    assert len(searched) == 2  # a rerank still reranks: its own score
    order = res["scores"].argsort(descending=True)
    top = dict(zip(res["candidates"][order].tolist(), res["scores"][order].tolist()))
    assert reranked == [(2, pytest.approx(top[2], rel=1e-5))]
    index.search = search
    every = Relocalizer(index, aligner=aligner, retrieval=retrieval, places=4)
    ref = Relocalizer(maps, [g.meta["source"] for g in maps], aligner, places=4)
    part = maps[1].subgraph(list(range(6))).transform(M)
    for f in (frame, part):
        got, want = every.localize(f), ref.localize(f)
        assert len(got.matches) >= 3
        assert sorted(n for n, _ in got.places) == sorted(n for n, _ in want.places)
        assert (got.map, got.same_place, got.accepted) == (
            want.map, want.same_place, want.accepted
        )  # fmt: skip
        assert [m[:2] for m in got.matches] == [m[:2] for m in want.matches]
        if want.T_map_from_frame is not None:
            np.testing.assert_allclose(
                got.T_map_from_frame, want.T_map_from_frame, atol=1e-3
            )
    # the stored graphs are read on demand into a bounded cache
    small = Relocalizer(index, aligner=aligner, retrieval=retrieval, cache=2)
    for g in maps:
        small.localize(g)
    assert len(small.maps._graphs) <= 2
    with pytest.raises(ValueError, match="retrieval checkpoint"):
        Relocalizer(index, aligner=aligner)
    other = copy.deepcopy(retrieval)  # another CLS model: its ranks mean nothing
    with torch.no_grad():
        next(other.embedding.parameters()).add_(1.0)
    with pytest.raises(DataError, match="another retrieval") as e:
        Relocalizer(index, aligner=aligner, retrieval=other)
    assert e.value.field == "retrieval"
    with pytest.raises(ValueError, match="names its scenes"):
        Relocalizer(index, ["a"], aligner, retrieval=retrieval)


def test_the_command_places_frames_in_a_scene_index(indexed_maps, tmp_path, capsys):
    maps, ix, a, r = indexed_maps
    folder = tmp_path / "frames"
    folder.mkdir()
    write_topology_map(maps[3], folder / "000.json")
    args = ["--map", str(ix), "--frames", str(folder), "--places", "1"]
    assert main([*args, "--ckpt", str(a), "--retrieval-ckpt", str(r)]) == 0
    answer = json.loads(capsys.readouterr().out.splitlines()[0])
    assert answer["places"][0]["map"] == "m3" and answer["frame"] == "000"
    assert answer["latency_ms"]["places"] > 0
    with pytest.raises(SystemExit) as e:  # an index needs both checkpoints
        main([*args, "--ckpt", str(a)])
    assert e.value.code == 2 and "--retrieval-ckpt" in capsys.readouterr().err
    frames = ["--frames", str(folder)]
    for bad, says in (
        ([*args, "--ckpt", str(a), "--retrieval-ckpt", str(r), "--places", "0"],
         "--places must be at least 1"),
        (["--map", str(folder / "000.json"), *frames, "--window-places", "-1"],
         "--window-places must be at least 0"),
        (["--map", str(folder / "000.json"), *frames, "--shortlist", "3"],
         "--shortlist goes with a scene index"),
    ):  # fmt: skip
        with pytest.raises(SystemExit) as e:
            main(bad)
        assert e.value.code == 2 and says in capsys.readouterr().err


def test_an_index_keeps_one_set_of_modalities(tmp_path, retrieval_checkpoints, capsys):
    """A map without visual features among maps with them is refused by name
    (before, with the demo checkpoint: a traceback from the index's packing)."""
    from sga.index.cli import main as index_main

    a, r = retrieval_checkpoints("lightglue", shared=True)
    maps = _chair_maps(np.random.default_rng(0), 2)
    maps[1] = dataclasses.replace(maps[1], vl=None)
    for g in maps:
        write_topology_map(
            g, tmp_path / "maps" / g.meta["source"] / "topology_map.json"
        )
    common = ["--align-ckpt", str(a), "--retrieval-ckpt", str(r)]
    with pytest.raises(SystemExit) as e:
        index_main(["build", *common, "--out", str(tmp_path / "ix"),
                    str(tmp_path / "maps")])  # fmt: skip
    err = capsys.readouterr().err
    # named by the file (this checkpoint needs VL on every graph; with a
    # learn_missing one, as make demo's, the index's own check names it)
    assert (
        e.value.code == 2 and "m1/topology_map.json" in err and "Traceback" not in err
    )


def test_a_map_without_objects_is_passed_over(retrieval_checkpoints, tmp_path):
    """An empty map among the places (a synthetic room with no objects, one in
    10,000) is never aligned: before, it stopped the stream with a DataError."""
    from sga import Aligner
    from sga.data.scene_graph import SceneGraph
    from sga.index import SceneIndex
    from sga.pipelines.place_maps import index_graphs
    from sga.pipelines.retrieval_eval import load_retrieval_model, share_encoder

    maps = _chair_maps(np.random.default_rng(0), 2)
    empty = SceneGraph(
        ids=[], names=[], pos=np.zeros((0, 3)), vl=np.zeros((0, 256)),
        text=np.zeros((0, 384)), size=np.zeros((0, 3)),
    )  # fmt: skip
    maps = [empty, *maps]
    names = ["empty", "m0", "m1"]
    torch.manual_seed(0)  # the untrained weights
    frame = maps[2].transform(random_yaw_motion(np.random.default_rng(1)))
    out = Relocalizer(maps, names, places=3).localize(frame)
    assert out.map == "m1" and "empty" in dict(out.places)
    a, r = retrieval_checkpoints("lightglue", shared=True)
    aligner, retrieval = Aligner.load(a), load_retrieval_model(r).eval()
    share_encoder(aligner.model, retrieval)
    index_graphs(aligner, retrieval, maps, names).save(tmp_path / "ix")
    index = SceneIndex.load(tmp_path / "ix")
    assert index.node_count(0) == 0 and index.node_count(2) == maps[2].num_nodes
    reloc = Relocalizer(index, aligner=aligner, retrieval=retrieval, places=3)
    assert reloc.localize(frame).map == "m1"
    only = Relocalizer(index, aligner=aligner, retrieval=retrieval, places=1)
    assert only.localize(empty.transform(np.eye(4))).source == "none"


def test_a_frame_that_saw_no_object_is_answered_not_refused(robot):
    house, apt, dsg = robot
    reloc = Relocalizer([apt, house], ["apartment", "house"], window=4)
    empty = dsg.subgraph([])
    out = reloc.localize(empty)  # no window, no track: nothing to say
    assert out.source == "none" and not out.accepted and out.places == []
    assert reloc.localize(dsg, odom=np.eye(4)).accepted
    out = reloc.localize(empty, odom=np.eye(4))  # placed through its window
    assert out.map == "house" and out.source in ("window", "odometry")
    assert "frame" not in out.latency_ms


def test_window_places_zero_aligns_the_submap_to_the_tracks_map_alone():
    maps = _chair_maps(np.random.default_rng(0))
    names = [g.meta["source"] for g in maps]
    sub = maps[1].transform(random_yaw_motion(np.random.default_rng(4)))
    for others in (0, 1, 2):
        reloc = Relocalizer(maps, names, window_places=others)
        assert len(reloc._window_places(sub)) == max(others, 1)  # no track yet
        reloc._track = (3, np.eye(4))
        found = reloc._window_places(sub)
        assert found[0][0] == 3 and len(found) == 1 + others
    with pytest.raises(ValueError, match="window_places"):
        Relocalizer(maps, names, window_places=-1)
    with pytest.raises(ValueError, match="align_options: inlier_threshold"):
        Relocalizer(maps, names, align_options={"inlier_threshold": float("nan")})
