"""Verification that respects partial observations: consistency, the maximum
consistent set, GNC-TLS, the keep/reject rules, and partial rescans of a real
scan."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from sga.geometry.consistency import (
    best_hypothesis,
    chance_consistent,
    consistency,
    max_consistent_set,
)
from sga.geometry.rigid import apply, kabsch, kabsch_upright, random_yaw_motion
from sga.geometry.verification import (
    gnc_tls_pose,
    place_decision,
    tolerances,
    verify,
)
from sga.metrics.registration import rre_deg, rte_m


def _motion(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.uniform(-5, 5, 3)
    return T


def test_consistency_by_hand():
    pos0 = np.array([[0.0, 0, 0], [1.0, 0, 0], [0.0, 2.0, 0]])
    pos1 = np.array([[5.0, 5, 0], [6.0, 5, 0], [5.0, 8.0, 0]])  # 2 -> 3 m away
    pairs = np.array([[0, 0], [1, 1], [2, 2], [0, 1]])
    tol = np.full(4, 0.2)
    ok = consistency(pos0, pos1, pairs, tol)
    assert ok[0, 1] and ok[1, 0]  # |1 - 1| = 0
    assert not ok[0, 2]  # |2 - 3| = 1 > 0.4
    assert not ok[0, 3] and not ok[1, 3]  # share a node of A / of B
    assert not ok.diagonal().any()
    # a larger tolerance (a big, partly seen object) accepts the 1 m change
    assert consistency(pos0, pos1, pairs, np.full(4, 0.6))[0, 2]


def test_max_consistent_set_finds_the_inliers_among_outliers():
    rng = np.random.default_rng(0)
    pos0 = rng.uniform(0, 8, (30, 3))
    T = _motion(1)
    pos1 = apply(T, pos0) + rng.normal(0, 0.03, (30, 3))
    inl = np.stack([np.arange(20), np.arange(20)], 1)
    out = np.stack([np.arange(20, 30), rng.permutation(np.arange(20, 30))], 1)
    wrong = np.stack([rng.integers(0, 20, 15), rng.integers(0, 30, 15)], 1)
    pairs = np.concatenate([inl, out, wrong])
    scores = rng.uniform(0.5, 1.0, len(pairs))
    tol = tolerances(np.zeros(30), np.zeros(30), pairs, 0.2, 0.0)
    keep = max_consistent_set(consistency(pos0, pos1, pairs, tol), scores)
    got = {tuple(p) for p in pairs[keep]}
    assert {tuple(p) for p in inl} <= got
    assert len(got - {tuple(p) for p in inl} - {(i, i) for i in range(30)}) == 0


def test_gnc_tls_equals_kabsch_on_clean_data_and_ignores_outliers():
    rng = np.random.default_rng(2)
    src = rng.uniform(-3, 3, (25, 3))
    T = _motion(3)
    dst = apply(T, src)
    est, inl = gnc_tls_pose(src, dst, np.full(25, 0.2))
    np.testing.assert_allclose(est, T, atol=1e-8)
    assert inl.all()
    dst[:6] += rng.uniform(2, 4, (6, 3))  # 6 gross outliers
    est, inl = gnc_tls_pose(src, dst, np.full(25, 0.2))
    assert rre_deg(est, T) < 0.1 and rte_m(est, T) < 0.01
    assert not inl[:6].any() and inl[6:].all()


def _scene(seed: int):
    """12 objects; graph B is A moved, with object 0 (large) seen in part."""
    rng = np.random.default_rng(seed)
    pos0 = rng.uniform(0, 6, (12, 3))
    size0 = np.full((12, 3), 0.3)
    size0[0] = [3.0, 2.0, 1.0]  # half diagonal 1.87 m
    T = _motion(seed + 10)
    pos1 = apply(T, pos0)
    pos1[0] += [0.6, 0.3, 0.0]  # the large object's centre moved 0.67 m
    return pos0, pos1, size0, size0.copy(), T


def test_partly_seen_large_objects_are_kept_and_swaps_are_fixed():
    pos0, pos1, size0, size1, T = _scene(0)
    m = len(pos0)
    model = np.arange(m)
    model[[3, 4]] = [4, 3]  # two objects swapped by the matcher
    sim = np.full((m, m), 0.2)
    sim[np.arange(m), np.arange(m)] = 0.9
    sim[3, 4] = sim[4, 3] = 0.9  # same label and look: swapped
    cand = np.stack([np.arange(m), model], 1)
    v = verify(
        pos0, pos1, size0, size1, cand, np.full(m, 0.9), model, np.full(m, 0.5), sim
    )
    assert v.transformation is not None and rre_deg(v.transformation, T) < 1.0
    np.testing.assert_array_equal(v.matches0, np.arange(m))
    assert v.status[0] == "verified"  # 0.67 m off, within 0.2 + 0.5 * 1.87 m
    assert v.status[3] == v.status[4] == "reassociated"  # the pose fixed the swap
    # with one radius of 0.2 m (no extent term) the large object would be lost
    v0 = verify(
        pos0,
        pos1,
        size0,
        size1,
        cand,
        np.full(m, 0.9),
        model,
        np.full(m, 0.5),
        sim,
        beta=0.0,
        reject_factor=1.0,
    )
    assert v0.matches0[0] == -1


def test_no_consistent_triple_returns_the_model_matches_unverified():
    pos0 = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    pos1 = pos0 + 3.0
    size = np.full((2, 3), 0.2)
    model = np.array([0, 1])
    v = verify(
        pos0,
        pos1,
        size,
        size,
        np.stack([model, model], 1),
        np.ones(2),
        model,
        np.ones(2),
        np.ones((2, 2)),
    )
    assert v.transformation is None
    np.testing.assert_array_equal(v.matches0, model)
    assert list(v.status) == ["unverified", "unverified"]


def test_partial_rescans_of_the_shared_scan(shared_scan):
    """Partial views (crop, 1-3 viewpoints, dropouts) under a random motion: the
    verified matches are never worse than the matcher's own, and the pose from
    box centres alone is within a few degrees (bench/bench_partial.py: 60 trials)."""
    from sga.geometry.partial import rescan_pair
    from sga.pipelines.align_graphs import align
    from sga.pipelines.align_report import metrics

    scan, names = shared_scan
    for trial in range(3):
        pair = rescan_pair(scan.xyz, scan.instance_ids, names, seed=0, trial=trial)
        # the views really are partial: boxes of matched objects changed
        gt = pair.matches0
        moved = (pair.graph0.size[gt >= 0] - pair.graph1.size[gt[gt >= 0]]).abs()
        assert float(moved.max()) > 0.3
        r = align(pair.graph0, pair.graph1)
        raw = metrics(r.model_matches0, gt)["f1"]
        ver = metrics(r.matches0, gt)["f1"]
        assert ver >= raw and ver >= 0.85, (trial, raw, ver)
        assert rre_deg(r.transformation, pair.T_true) < 5.0
        assert rte_m(r.transformation, pair.T_true) < 0.5


def test_same_place_on_rescans_and_not_on_other_rooms(shared_scan, tmp_path_factory):
    """Partial rescans of one room are the same place; a view of the shared scan
    against synthetic rooms, and two different synthetic rooms, are not."""
    from sga.data import ScanNetSGDataModule
    from sga.data.pair import graphs_from_pair
    from sga.geometry.partial import rescan_pair
    from sga.pipelines.align_graphs import align

    scan, names = shared_scan
    views = [
        rescan_pair(scan.xyz, scan.instance_ids, names, seed=2, trial=t)
        for t in range(2)
    ]
    for pair in views:
        r = align(pair.graph0, pair.graph1)
        assert r.same_place and r.confidence >= 0.3
    dm = ScanNetSGDataModule(
        synth_preset="tiny",
        task="s2s",
        cache_dir=str(tmp_path_factory.mktemp("sp") / "cache"),
    )
    dm.prepare_data()
    dm.setup()
    ds = dm.datasets["training"][0]
    rooms = {}
    for i in range(len(ds)):
        p = ds[i]
        rooms.setdefault(str(p.scene1).rsplit("_", 1)[0], graphs_from_pair(p)[1])
    assert len(rooms) >= 2
    synth = list(rooms.values())
    for g in synth:
        r = align(views[0].graph0, g)
        assert r.same_place is not True, (r.num_inliers, r.chance)
    r = align(synth[0], synth[1], keep_text=True)
    assert r.same_place is not True, (r.num_inliers, r.chance)


def test_kabsch_upright_recovers_a_yaw_motion_and_matches_kabsch():
    rng = np.random.default_rng(3)
    src = rng.uniform(-4, 4, (12, 3))
    T = random_yaw_motion(rng)
    dst = apply(T, src)
    for fit in (kabsch_upright, kabsch):
        got = fit(src, dst)
        assert rre_deg(got, T) < 1e-6 and rte_m(got, T) < 1e-9
    # three nearly coplanar objects: any rotation may tilt; upright cannot
    flat = np.array([[0.0, 0, 1], [2.0, 0, 1.02], [0, 3.0, 0.98]])
    noisy = apply(T, flat) + rng.normal(scale=0.05, size=(3, 3))
    got = kabsch_upright(flat, noisy)
    assert abs(got[2, 2] - 1.0) < 1e-12 and rre_deg(got, T) < 5.0


def test_upright_consistency_keeps_height_differences_apart():
    pos0 = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    pos1 = np.array([[0.0, 0, 0], [0.6, 0, 0.8]])  # same distance, tilted
    pairs = np.array([[0, 0], [1, 1]])
    tol = np.full(2, 0.05)
    assert consistency(pos0, pos1, pairs, tol)[0, 1]
    assert not consistency(pos0, pos1, pairs, tol, upright=True)[0, 1]
    level = np.array([[3.0, 1, 0], [3.0, 2, 0]])  # a yaw and a shift
    assert consistency(pos0, level, pairs, tol, upright=True)[0, 1]


def test_the_best_supported_clique_beats_a_heavier_chance_clique():
    """Labels alone: a chance set agrees in distances as well as the true one;
    the pose of the true one explains more of the candidates."""
    rng = np.random.default_rng(5)
    pos0 = rng.uniform(0, 8, (10, 3))
    T = random_yaw_motion(rng)
    pos1 = apply(T, pos0)
    true = np.stack([np.arange(10), np.arange(10)], 1)
    wrong = np.stack([np.arange(10), rng.permutation(10)], 1)
    pairs = np.concatenate([true, wrong])
    tol = np.full(len(pairs), 0.1)
    scores = np.r_[np.full(10, 0.5), np.full(10, 1.0)]  # the wrong ones look better
    c = best_hypothesis(pos0, pos1, pairs, tol, scores, upright=True)
    assert set(c.tolist()) <= set(range(10)) and len(c) >= 8


def test_chance_level_grows_with_repeated_labels():
    rng = np.random.default_rng(0)
    pos0, pos1 = rng.uniform(0, 6, (8, 3)), rng.uniform(0, 6, (30, 3))
    every = np.array([(i, j) for i in range(8) for j in range(30)])  # one label
    few = np.stack([np.arange(8), np.arange(8)], 1)  # distinctive objects
    many = chance_consistent(
        pos0, pos1, every, np.full(len(every), 0.3), np.ones(len(every))
    )
    one = chance_consistent(pos0, pos1, few, np.full(8, 0.3), np.ones(8))
    assert many >= 5 > one


def test_place_decision_has_three_answers():
    verified = np.array(["verified"] * 8 + [""] * 2, dtype=object)
    assert place_decision(8, 2, verified, 10, 30)[1] is True
    assert place_decision(8, 5, verified, 10, 30)[1] is None  # not 2x chance
    assert place_decision(4, 5, verified, 10, 30)[1] is False  # chance does it
    assert place_decision(0, 0, verified, 10, 30) == (0.0, False)
    assert place_decision(0, 0, verified[:3], 3, 30) == (0.0, None)  # too small
    none = np.full(10, "", dtype=object)
    assert place_decision(8, 2, none, 10, 30)[1] is None  # nothing agrees
