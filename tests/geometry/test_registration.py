"""Registration, its metrics and cross-scan association (synthetic + real scans)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sga.geometry import graph_from_labelled_points, instance_names, load_scan
from sga.geometry.association import associate_instances
from sga.geometry.registration import (
    evaluate_registration,
    register,
    register_with_instances,
)
from sga.metrics.registration import registration_metrics, rre_deg, rte_m

SCANS = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "scannet"
SCANS = SCANS / "scans"


def _rigid(seed: int, max_t: float = 5.0) -> np.ndarray:
    """Random rotation (any axis/angle) and a translation of length <= max_t."""
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    d = rng.normal(size=3)
    T[:3, 3] = d / np.linalg.norm(d) * rng.uniform(0.5, max_t)
    return T


def _move(xyz: np.ndarray, T: np.ndarray) -> np.ndarray:
    return xyz @ T[:3, :3].T + T[:3, 3]


def _scan(scene: str):
    if not (SCANS / scene).is_dir():
        pytest.skip(f"shared ScanNet scan {scene} not available")
    return load_scan(SCANS / scene)


def test_rre_rte_and_success_rates_hand_computed() -> None:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    T[:3, 3] = [3.0, 4.0, 0.0]
    assert rre_deg(T, np.eye(4)) == pytest.approx(30.0)
    assert rte_m(T, np.eye(4)) == pytest.approx(5.0)
    small = np.eye(4)
    small[:3, :3] = Rotation.from_euler("x", 4, degrees=True).as_matrix()
    small[:3, 3] = [0.3, 0, 0]
    mid = np.eye(4)
    mid[:3, 3] = [0.8, 0, 0]
    m = registration_metrics([small, mid, T], [np.eye(4)] * 3, times=[1.0, 2.0, 3.0])
    assert m["sr@0.5m_5deg"] == pytest.approx(1 / 3)
    assert m["sr@1m_10deg"] == pytest.approx(2 / 3)
    assert m["sr@2m_15deg"] == pytest.approx(2 / 3)
    assert m["rre@0.5m_5deg"] == pytest.approx(4.0)
    assert m["rte@1m_10deg"] == pytest.approx(0.55)
    assert m["time_s"] == 2.0 and m["n"] == 3


def test_evaluate_registration_hand_computed() -> None:
    src = np.array([[0.0, 0, 0], [1.0, 0, 0], [5.0, 0, 0]])
    tgt = np.array([[0.03, 0, 0], [1.08, 0, 0]])
    ev = evaluate_registration(src, tgt, np.eye(4), voxel=None)
    assert ev[0.05]["fitness"] == pytest.approx(1 / 3)
    assert ev[0.05]["inlier_rmse"] == pytest.approx(0.03)
    assert ev[0.05]["overlap"] == pytest.approx(1 / 2)
    assert ev[0.1]["fitness"] == pytest.approx(2 / 3)
    assert ev[0.1]["inlier_rmse"] == pytest.approx(np.sqrt((0.03**2 + 0.08**2) / 2))


def test_evaluate_registration_equals_brute_force_distances() -> None:
    """The bounded nearest-neighbour query gives the all-pairs answer."""
    from sga.geometry.rigid import apply

    rng = np.random.default_rng(3)
    src = rng.random((300, 3))
    T = np.eye(4)
    T[:3, 3] = [0.5, -0.2, 0.3]
    tgt = apply(T, src[:200]) + rng.normal(scale=0.02, size=(200, 3))
    d = np.linalg.norm(apply(T, src)[:, None] - tgt[None], axis=-1)
    ev = evaluate_registration(src, tgt, T, (0.02, 0.05), voxel=None)
    for thr in (0.02, 0.05):
        near = d.min(1) <= thr
        assert ev[thr]["fitness"] == pytest.approx(near.mean())
        rmse = np.sqrt((d.min(1)[near] ** 2).mean())
        assert ev[thr]["inlier_rmse"] == pytest.approx(rmse)
        assert ev[thr]["overlap"] == pytest.approx((d.min(0) <= thr).mean())
    assert 0 < ev[0.02]["fitness"] < ev[0.05]["fitness"] < 1


def test_synthetic_fpfh_recovers_motion_deterministically() -> None:
    rng = np.random.default_rng(0)
    # an asymmetric "room corner": three planes and a box on the floor
    n = 4000
    pts = np.concatenate(
        [
            np.c_[rng.random(n) * 3, rng.random(n) * 2, np.zeros(n)],
            np.c_[np.zeros(n), rng.random(n) * 2, rng.random(n) * 1.5],
            np.c_[rng.random(n) * 3, np.zeros(n), rng.random(n) * 1.5],
            (rng.random((n, 3)) - 0.5) * [0.6, 0.4, 0.5] + [1.8, 1.2, 0.25],
        ]
    )
    T = _rigid(3)
    moved = _move(pts, np.linalg.inv(T))  # register(moved -> pts) must return T
    r1 = register(moved, pts, "fpfh", voxel=0.05, seed=0)
    r2 = register(moved, pts, "fpfh", voxel=0.05, seed=0)
    assert rre_deg(r1.transformation, T) < 2 and rte_m(r1.transformation, T) < 0.05
    np.testing.assert_allclose(r1.transformation, r2.transformation, atol=1e-9)
    assert r1.fitness > 0.9 and r1.time_s > 0
    # "points" starts from the identity pose: a small motion is recovered
    S = np.eye(4)
    S[:3, 3] = [0.05, -0.03, 0.0]
    rp = register(_move(pts, np.linalg.inv(S)), pts, "points", voxel=0.05)
    assert rte_m(rp.transformation, S) < 0.03


@pytest.mark.slow  # 45 s on two cores
def test_real_scans_register_and_associate() -> None:
    a, b = _scan("scene0000_00"), _scan("scene0000_01")
    M = _rigid(7)  # move scan 01 far away so the registration is global
    src = _move(b.xyz, M)
    r = register(src, a.xyz, "fpfh", voxel=0.05, seed=0)
    ev = evaluate_registration(src, a.xyz, r.transformation)
    assert ev[0.05]["fitness"] >= 0.6, ev
    assert ev[0.10]["fitness"] >= ev[0.05]["fitness"]
    assert 0 < ev[0.05]["inlier_rmse"] <= 0.05
    na = instance_names(a.instance_ids, a.sem_labels)
    nb = instance_names(b.instance_ids, b.sem_labels)
    ga, ca = graph_from_labelled_points(
        a.xyz, a.instance_ids, na, text=False, return_points=True
    )
    gb, cb = graph_from_labelled_points(
        src, b.instance_ids, nb, text=False, return_points=True
    )
    pairs = associate_instances(cb, ca, nb, na, r.transformation)
    assert len(pairs) >= 30
    assert all(nb[int(x)] == na[int(y)] for x, y, _ in pairs)
    assert len({x for x, _, _ in pairs}) == len(pairs) == len({y for _, y, _ in pairs})
    # without the label check, geometry alone already pairs mostly equal labels
    geo = associate_instances(cb, ca, None, None, r.transformation, min_iou=0.3)
    agree = np.mean([nb[int(x)] == na[int(y)] for x, y, _ in geo])
    assert len(geo) >= 15 and agree >= 0.85
    # associated nodes land on each other once scan 01 is registered
    ia, ib = {i: j for j, i in enumerate(ga.ids)}, {i: j for j, i in enumerate(gb.ids)}
    moved = _move(gb.pos.double().numpy(), r.transformation)
    d = [np.linalg.norm(moved[ib[x]] - ga.pos[ia[y]].numpy()) for x, y, _ in pairs]
    assert np.median(d) < 0.15


def test_associate_synthetic_cubes() -> None:
    g = np.stack(np.meshgrid(*[np.arange(10) * 0.1 + 0.05] * 3), -1).reshape(-1, 3)
    ca = {"1": g, "2": g + [3, 0, 0]}
    cb = {"x": g + [0.02, 0, 0], "y": g + [3.5, 0, 0], "z": g + [10, 0, 0]}
    out = associate_instances(
        ca, cb, {"1": "a", "2": "b"}, {"x": "a", "y": "c", "z": "b"}
    )
    assert [(p[0], p[1]) for p in out] == [("1", "x")]
    out = associate_instances(ca, cb, voxel=0.1)
    assert [(p[0], p[1]) for p in out] == [("1", "x"), ("2", "y")]
    assert out[0][2] == pytest.approx(1.0) and out[1][2] == pytest.approx(0.5 / 1.5)


@pytest.mark.slow  # 21 s on two cores; bench_geometry measures the same
def test_cropped_fpfh_recovers_random_motion_of_half_scan() -> None:
    a = _scan("scene0000_00")
    half = a.xyz[:, 0] < np.median(a.xyz[:, 0])
    names = instance_names(a.instance_ids, a.sem_labels)
    ids_half = a.instance_ids[half]
    pairs = []
    for i in np.unique(ids_half):
        inside = (ids_half == i).sum() / (a.instance_ids == i).sum()
        if i and inside > 0.9 and names[int(i)] not in {"wall", "floor", "ceiling"}:
            pairs.append((int(i), int(i)))
    assert len(pairs) >= 5
    for seed in (0, 1):
        M = _rigid(seed)
        src = _move(a.xyz[half], M)
        r = register_with_instances(
            src,
            a.xyz,
            ids_half,
            a.instance_ids,
            pairs,
            method="cropped_fpfh",
            seed=seed,
        )
        T_gt = np.linalg.inv(M)
        assert rre_deg(r.transformation, T_gt) < 5.0
        assert rte_m(r.transformation, T_gt) < 0.5
        assert r.info["target_points"] < len(a.xyz)
    r = register_with_instances(
        src, a.xyz, ids_half, a.instance_ids, pairs, method="one2one_fpfh"
    )
    assert rre_deg(r.transformation, T_gt) < 5.0 and rte_m(r.transformation, T_gt) < 0.5
    assert r.info["pairs_used"] == len(pairs)
    none = register_with_instances(
        src, a.xyz, ids_half, a.instance_ids, [(999, 999)], method="cropped_fpfh"
    )
    assert none.info["reason"] and np.allclose(none.transformation, np.eye(4))


def test_kiss_matcher_recovers_random_motions_of_half_scan() -> None:
    pytest.importorskip("kiss_matcher", reason="the optional kiss-matcher package")
    a = _scan("scene0000_00")
    half = a.xyz[a.xyz[:, 0] < np.median(a.xyz[:, 0])]
    for seed in (0, 1, 2):
        M = _rigid(seed)
        r = register(_move(half, M), a.xyz, "kiss")
        T_gt = np.linalg.inv(M)
        # after ICP: as close as FPFH + RANSAC gets (bench/bench_registration.py)
        assert rre_deg(r.transformation, T_gt) < 1.0, seed
        assert rte_m(r.transformation, T_gt) < 0.05, seed
        assert r.method == "kiss" and r.num_correspondences > 10


def _hide_module(monkeypatch, module: str) -> None:  # noqa: ANN001
    """Make `import module` fail as if the optional package were not installed."""
    import builtins

    real = builtins.__import__

    def hidden(name, *args, **kwargs):  # noqa: ANN002, ANN003
        if name == module:
            raise ImportError(f"No module named {module!r}")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", hidden)


def test_kiss_without_the_package_is_a_clear_import_error(monkeypatch) -> None:
    _hide_module(monkeypatch, "kiss_matcher")
    pts = np.random.default_rng(0).random((200, 3))
    with pytest.raises(ImportError, match="pip install kiss-matcher"):
        register(pts, pts, "kiss")


def _rotation_about(axis: np.ndarray, deg: float) -> np.ndarray:
    return Rotation.from_rotvec(
        np.deg2rad(deg) * axis / np.linalg.norm(axis)
    ).as_matrix()


def test_small_gicp_refinement_converges_from_a_perturbed_start() -> None:
    """From starts 3-4 deg / 10 cm off, GICP lands on the half scan's true pose;
    the exact half-scan motion is the ground truth (the scan itself)."""
    pytest.importorskip("small_gicp", reason="the optional small-gicp package")
    from sga.geometry.registration import refine_icp

    a = _scan("scene0000_00")
    half = a.xyz[a.xyz[:, 0] < np.median(a.xyz[:, 0])]
    rng = np.random.default_rng(0)
    for seed in (0, 1):
        M = _rigid(seed)
        T_gt = np.linalg.inv(M)
        off = np.eye(4)
        off[:3, :3] = _rotation_about(rng.normal(size=3), rng.uniform(3, 4))
        off[:3, 3] = rng.normal(size=3) * 0.06
        r = refine_icp(_move(half, M), a.xyz, off @ T_gt, backend="small_gicp")
        assert rre_deg(r.transformation, T_gt) < 0.5, seed
        assert rte_m(r.transformation, T_gt) < 0.03, seed
        assert r.fitness > 0.9 and r.method == "icp"


def test_icp_backend_is_checked_and_a_missing_package_is_a_clear_error(
    monkeypatch,
) -> None:
    pts = np.random.default_rng(0).random((200, 3))
    with pytest.raises(ValueError, match="icp_backend"):
        register(pts, pts, "points", icp_backend="gicp")
    _hide_module(monkeypatch, "small_gicp")
    with pytest.raises(ImportError, match="pip install small-gicp"):
        register(pts, pts, "points", icp_backend="small_gicp", voxel=0.1)
