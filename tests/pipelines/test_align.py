"""`python -m sga.align`: the real map against a moved, cropped, noised copy."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from sga.align import main
from sga.data.io import read_topology_map, write_topology_map
from sga.data.scene_graph import SceneGraph
from sga.metrics.registration import rre_deg, rte_m
from sga.pipelines.align_candidates import with_text_dim, zero_shot_similarity
from sga.pipelines.align_graphs import align
from sga.pipelines.align_report import ground_truth, metrics

REPO = Path(__file__).resolve().parents[2]


def exit_code(argv: list[str]) -> int:
    """`sga.align`'s exit status: main's return value, or SystemExit's code."""
    try:
        return main(argv)
    except SystemExit as e:
        return int(e.code)


REAL_MAP = REPO.parent / "shared" / "data" / "scannet-sg" / "scene0000_00"
REAL_MAP = REAL_MAP / "topology_map.json"


def moved_copy(
    graph: SceneGraph,
    seed: int,
    keep: float = 0.6,
    feature_noise: float = 0.3,
    pos_noise: float = 0.01,
    max_translation: float = 5.0,
) -> tuple[SceneGraph, np.ndarray]:
    """A rigidly moved, spatially cropped, feature-noised copy and its GT B<-A.

    Rotation: uniform over SO(3) (yaw, pitch and roll). Translation: a random
    direction, length uniform in [0, max_translation]. Crop: the `keep` fraction of
    nodes nearest to a random node (spatially contiguous). Features: Gaussian noise
    of `feature_noise` x the row norm in total (cosine to the original about
    1 / sqrt(1 + feature_noise^2) = 0.96 for 0.3, as between views of one object in
    the real map: same-label VL cosine 0.958), re-scaled to the original norm.
    Positions: Gaussian noise of `pos_noise` metres per axis.
    """
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    d = rng.normal(size=3)
    T[:3, 3] = d / np.linalg.norm(d) * rng.uniform(0, max_translation)
    pos = graph.pos.double().numpy()
    centre = pos[rng.integers(len(pos))]
    k = int(round(keep * graph.num_nodes))
    idx = np.sort(np.argsort(np.linalg.norm(pos - centre, axis=1))[:k])
    a = graph.subgraph(idx).transform(T)

    def noise(x: torch.Tensor) -> torch.Tensor:
        x = x.double().numpy()
        n = np.linalg.norm(x, axis=1, keepdims=True)
        y = x + rng.normal(size=x.shape) * feature_noise * n / np.sqrt(x.shape[1])
        return torch.from_numpy(y / np.linalg.norm(y, axis=1, keepdims=True) * n)

    a = replace(
        a,
        vl=noise(a.vl),
        text=noise(a.text),
        pos=a.pos + torch.from_numpy(rng.normal(scale=pos_noise, size=(k, 3))),
        meta={},
    )
    return SceneGraph(**{**a.__dict__}), np.linalg.inv(T)


@pytest.fixture(scope="module")
def real_map() -> Path:
    if not REAL_MAP.exists():
        pytest.skip(f"real data not available: {REAL_MAP} is missing")
    return REAL_MAP


@pytest.fixture(scope="module")
def moved_files(real_map, tmp_path_factory) -> list[tuple[Path, np.ndarray, int]]:
    """Three moved/cropped/noised copies of the real map written as topology maps."""
    d = tmp_path_factory.mktemp("align")
    g = read_topology_map(real_map)
    out = []
    for seed in (0, 1, 2):
        a, T = moved_copy(g, seed)
        write_topology_map(a, d / f"a{seed}.json")
        out.append((d / f"a{seed}.json", T, a.num_nodes))
    return out


def test_moved_copy_is_what_it_claims(real_map):
    g = read_topology_map(real_map)
    a, T_ba = moved_copy(g, 3, pos_noise=0.0)
    assert a.num_nodes == round(0.6 * g.num_nodes)
    idx = [g.ids.index(i) for i in a.ids]
    back = a.pos.double().numpy() @ T_ba[:3, :3].T + T_ba[:3, 3]
    np.testing.assert_allclose(back, g.pos[idx].double().numpy(), atol=1e-9)
    cos = torch.nn.functional.cosine_similarity(a.vl, g.vl[idx].to(a.vl.dtype))
    assert 0.9 < float(cos.mean()) < 0.99
    torch.testing.assert_close(a.vl.norm(dim=1), g.vl[idx].norm(dim=1))


def test_zero_shot_cli_recovers_correspondences_and_transform(
    real_map, moved_files, tmp_path, capsys
):
    for path, T_gt, n in moved_files:
        out = tmp_path / f"{path.stem}.result.json"
        rc = main([str(path), str(real_map), "--zero-shot", "--out", str(out)])
        assert rc == 0
        doc = json.loads(out.read_text())
        gt = {m["id_a"]: m["id_a"] for m in doc["matches"]}  # same ids = same object
        correct = sum(m["id_a"] == m["id_b"] for m in doc["matches"])
        assert correct >= 0.95 * n, (path.name, correct, n)
        assert len(doc["matches"]) - correct <= 0.05 * n
        T = np.asarray(doc["transform_b_from_a"])
        assert rre_deg(T, T_gt) < 2.0 and rte_m(T, T_gt) < 0.05
        assert doc["verified"] and doc["num_inliers"] >= 0.9 * n
        assert all(0 <= m["distance"] < 0.2 for m in doc["matches"])
        assert len(gt) == len(doc["matches"])
    err = capsys.readouterr().err
    assert "768-d text features; the label names embedded" in err


def test_geometric_verification_is_what_recovers_the_matches(real_map):
    """Swap the VL features of same-label objects in A (appearance now points at
    the wrong instance): cosine argmax fails on them, the transform fixes them."""
    g = read_topology_map(real_map)
    a, _ = moved_copy(g, 4)
    vl = a.vl.clone()
    names = np.array(a.names)
    swapped = 0
    for name in set(a.names):
        idx = np.flatnonzero(names == name)
        if len(idx) > 1:
            vl[idx] = a.vl[np.roll(idx, 1)]
            swapped += len(idx)
    a = replace(a, vl=vl)
    gt = ground_truth(a, g, by_id=True)
    sim = zero_shot_similarity(with_text_dim(a, 384), with_text_dim(g, 384))
    argmax = torch.where(sim.max(1).values > 0.8, sim.argmax(1), -1).numpy()
    assert swapped >= 6
    # every node of A has a partner in B: accuracy = share of correct matches
    assert metrics(argmax, gt)["accuracy"] <= 1 - swapped / a.num_nodes + 0.05
    r = align(a, g)
    assert metrics(r.matches0, gt)["accuracy"] >= 0.95
    assert metrics(r.matches0, gt)["precision"] >= 0.95


def test_png_and_gt_file(real_map, moved_files, tmp_path):
    path, _, _ = moved_files[0]
    a = read_topology_map(path)
    gt_file = tmp_path / "gt.json"
    gt_file.write_text(json.dumps({i: i for i in a.ids[:5]}))
    out, png = tmp_path / "r.json", tmp_path / "r.png"
    rc = main(
        [str(path), str(real_map), "--out", str(out), "--png", str(png)]
        + ["--gt", str(gt_file)]
    )
    assert rc == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    m = json.loads(out.read_text())["metrics"]
    # 5 GT pairs all found, the other matches count as false positives
    assert m["recall"] == 1.0 and m["precision"] < 0.5
    rc = main([str(path), str(real_map), "--out", str(out), "--gt-by-id"])
    m = json.loads(out.read_text())["metrics"]
    assert rc == 0 and m["accuracy"] >= 0.95 and m["precision"] >= 0.95


def test_unreadable_inputs_exit_2_with_a_clear_message(real_map, tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    out = tmp_path / "r.json"
    assert exit_code([str(bad), str(real_map), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "not valid JSON" in err and "Traceback" not in err
    missing = tmp_path / "missing.json"
    assert exit_code([str(real_map), str(missing), "--out", str(out)]) == 2
    assert str(missing) in capsys.readouterr().err
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"nodes": []}))
    assert exit_code([str(other), str(real_map), "--out", str(out)]) == 2
    assert "object_nodes" in capsys.readouterr().err
    assert not out.exists()


def test_module_entry_point_exit_code(tmp_path):
    bad = tmp_path / "x.json"
    bad.write_text("[]")
    p = subprocess.run(
        [sys.executable, "-m", "sga.align", str(bad), str(bad), "--out", "o.json"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert str(bad) in p.stderr


def test_too_few_candidates_returns_unverified_matches():
    rng = np.random.default_rng(0)
    vl = rng.normal(size=(2, 8))
    g0 = SceneGraph(["a", "b"], ["x", "y"], rng.normal(size=(2, 3)), vl, vl)
    g1 = SceneGraph(["a", "b"], ["x", "y"], rng.normal(size=(2, 3)), vl, vl)
    notes: list[str] = []
    r = align(g0, g1, keep_text=True, notes=notes)
    assert not r.verified and r.transformation is None
    assert r.matches0.tolist() == [0, 1]  # identical features: cosine 1
    assert "no rigid transform" in notes[0]


# ---------------------------------------------------------------------------
# checkpoints


def test_checkpoint_path_reembeds_text_and_runs(
    real_map, moved_files, tmp_path, capsys, tiny_checkpoint
):
    """The released maps' 768-d text is re-embedded from the label names (SBERT,
    384-d), and the command's model matches and scores are the checkpoint's own:
    ``Aligner.match`` on the re-embedded graphs, for each allocator."""
    from sga.pipelines.aligner import Aligner

    ckpt = tiny_checkpoint()
    path, _, n = moved_files[0]
    g0, g1 = (with_text_dim(read_topology_map(p), 384) for p in (path, real_map))
    aligner = Aligner.load(ckpt)
    out = tmp_path / "r.json"
    for alloc in ("mcf", "mnn"):
        rc = main(
            [str(path), str(real_map), "--ckpt", str(ckpt), "--allocator", alloc]
            + ["--out", str(out)]
        )
        assert rc == 0
        doc = json.loads(out.read_text())
        assert doc["checkpoint"] == str(ckpt) and doc["allocator"] == alloc
        assert doc["num_nodes_a"] == n
        ref = aligner.match(g0, g1, allocator=alloc)
        got = np.full(n, -1)
        for m in doc["model_matches"]:
            got[m["index_a"]] = m["index_b"]
            p = float(ref["scores"][m["index_a"], m["index_b"]])
            assert m["score"] == pytest.approx(p, abs=1e-6)
        np.testing.assert_array_equal(got, ref["matches0"].numpy())
        # the final (verified or re-associated) matches carry the checkpoint's
        # probability of their pair, whatever decided them
        assert doc["matches"], "the moved copy has geometry enough to match"
        for m in doc["matches"]:
            p = float(ref["scores"][m["index_a"], m["index_b"]])
            assert m["score"] == pytest.approx(p, abs=1e-6)
    err = capsys.readouterr().err
    assert "768-d text features; the label names embedded with SBERT (384-d)" in err


def test_bf16_matcher_scores_like_float32(
    real_map, moved_files, tmp_path, tiny_checkpoint
):
    from sga.pipelines.aligner import Aligner

    ckpt = tiny_checkpoint()
    g0, g1 = (
        with_text_dim(read_topology_map(p), 384) for p in (moved_files[0][0], real_map)
    )
    ref = Aligner.load(ckpt).match(g0, g1)
    # the numbers, whatever this CPU's bf16 support (the check is tested below)
    fast = Aligner.load(ckpt, matcher_dtype=torch.bfloat16, check_dtype=False)
    assert next(fast.model.matcher.parameters()).dtype == torch.bfloat16
    assert next(fast.model.encoder.parameters()).dtype == torch.float32
    out = fast.match(g0, g1)
    assert out["scores"].dtype == torch.float32
    assert (out["scores"] - ref["scores"]).abs().max() < 0.05
    out_path = tmp_path / "r.json"
    args = [str(moved_files[0][0]), str(real_map), "--ckpt", str(ckpt), "--bf16"]
    assert main([*args, "--out", str(out_path)]) == 0
    with pytest.raises(SystemExit) as exc:  # nothing to run in bf16 without a model
        main([*args[:2], "--zero-shot", "--bf16", "--out", str(out_path)])
    assert exc.value.code == 2


def test_bf16_only_where_it_is_native(tiny_checkpoint, monkeypatch):
    import sga.hardware
    from sga.pipelines.aligner import Aligner

    ckpt = tiny_checkpoint()
    monkeypatch.setattr(sga.hardware, "cpu_flags", lambda: {"avx2", "avx512f"})
    with pytest.warns(UserWarning, match="not native.*stays float32"):
        slow = Aligner.load(ckpt, matcher_dtype=torch.bfloat16)
    assert next(slow.model.matcher.parameters()).dtype == torch.float32
    monkeypatch.setattr(sga.hardware, "cpu_flags", lambda: {"avx512f", "amx_bf16"})
    fast = Aligner.load(ckpt, matcher_dtype=torch.bfloat16)
    assert next(fast.model.matcher.parameters()).dtype == torch.bfloat16
    assert sga.hardware.bf16_support("cpu") == (True, "CPU with amx_bf16")


def test_checkpoint_with_other_vl_dim_is_a_clear_error(
    real_map, tmp_path, capsys, tiny_checkpoint
):
    ckpt = tiny_checkpoint("vl128.ckpt", vl_dim=128)
    out = tmp_path / "r.json"
    rc = exit_code(
        [str(real_map), str(real_map), "--ckpt", str(ckpt), "--out", str(out)]
    )
    assert rc == 2
    err = capsys.readouterr().err
    assert str(real_map) in err and "visual_embedding" in err and "128" in err
    assert "Traceback" not in err


def _without_vl(path: Path, out: Path) -> Path:
    g = read_topology_map(path)
    g.vl = None
    write_topology_map(g, out)
    return out


def test_graphs_without_visual_features_need_a_checkpoint_that_reads_them_absent(
    real_map, moved_files, tmp_path, capsys, tiny_checkpoint
):
    a = _without_vl(moved_files[0][0], tmp_path / "a_novl.json")
    out = tmp_path / "r.json"
    plain = tiny_checkpoint()
    assert exit_code([str(a), str(real_map), "--ckpt", str(plain), "--out", str(out)])
    err = capsys.readouterr().err
    assert "modality dropout" in err and str(a) in err and "Traceback" not in err
    ckpt = tiny_checkpoint("missing.ckpt", learn_missing=True)
    for first, used in ((moved_files[0][0], ["vl", "text"]), (a, ["text"])):
        argv = [str(first), str(real_map), "--ckpt", str(ckpt), "--out", str(out)]
        assert main(argv) == 0
        doc = json.loads(out.read_text())
        assert doc["modalities"] == used
        assert all(0.0 <= m["score"] <= 1.0 for m in doc["matches"] if m["score"])
    assert main([str(a), str(real_map), "--zero-shot", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["modalities"] == ["text"]


def _demo_checkpoint(tmp_path: Path, monkeypatch) -> tuple[Path, bool]:
    """The `make demo` checkpoint when present, else a 2-batch fit (code path only)."""
    found = sorted((REPO / "runs" / "demo").rglob("last.ckpt"))
    if found:
        return found[-1], True
    from sga.fit import main as fit_main

    monkeypatch.setenv("SGA_CACHE_DIR", str(tmp_path / "cache"))
    fit_main(
        [
            "fit",
            "--config",
            "demo.yaml",
            "--config",
            "debug/fast_dev_run.yaml",
            "--trainer.fast_dev_run=false",
            "--trainer.max_epochs=1",
            "--trainer.limit_train_batches=2",
            "--trainer.limit_val_batches=1",
            "--trainer.logger=false",
            "--model.init_args.encoder.init_args.width=32",
            "--model.init_args.encoder.init_args.out_dim=32",
            f"--trainer.default_root_dir={tmp_path / 'fit'}",
        ]
    )
    # the debug overlay has no callbacks: Lightning's default checkpoint is saved
    return next((tmp_path / "fit").rglob("*.ckpt")), False


@pytest.mark.slow
def test_demo_checkpoint_recovers_correspondences_and_transform(
    real_map, moved_files, tmp_path, monkeypatch
):
    ckpt, trained = _demo_checkpoint(tmp_path, monkeypatch)
    for path, T_gt, n in moved_files:
        out = tmp_path / f"{path.stem}.json"
        assert (
            main([str(path), str(real_map), "--ckpt", str(ckpt), "--out", str(out)])
            == 0
        )
        doc = json.loads(out.read_text())
        if not trained:
            pytest.skip(
                "no make demo checkpoint in runs/demo: the quality bound needs a "
                "trained model (run make demo first); the code path ran"
            )
        correct = sum(m["id_a"] == m["id_b"] for m in doc["matches"])
        assert correct >= 0.95 * n
        T = np.asarray(doc["transform_b_from_a"])
        assert rre_deg(T, T_gt) < 2.0 and rte_m(T, T_gt) < 0.05


@pytest.mark.parametrize(
    ("flag", "value", "says"),
    [
        ("--inlier-threshold", "-1", "--inlier-threshold must be finite and > 0"),
        ("--inlier-threshold", "nan", "--inlier-threshold must be finite and > 0"),
        ("--extent-factor", "-0.5", "--extent-factor must be finite and >= 0"),
        ("--min-similarity", "nan", "--min-similarity must be finite"),
        ("--keep-score", "inf", "--keep-score must be finite"),
        ("--topk", "0", "--topk must be at least 1"),
    ],
)
def test_a_tolerance_that_means_nothing_is_refused(flag, value, says, capsys):
    """A negative or NaN tolerance accepted nothing and answered "not the same
    place", exit 0; it is now an argument error (the API: a ValueError)."""
    with pytest.raises(SystemExit) as e:
        main(["a.json", "b.json", flag, value, "--out", "x.json"])
    assert e.value.code == 2 and says in capsys.readouterr().err
    g = SceneGraph(ids=["0"], names=["chair"], pos=np.zeros((1, 3)))
    key = flag[2:].replace("-", "_")
    with pytest.raises(ValueError, match=key):
        align(g, g, **{key: int(value) if key == "topk" else float(value)})
