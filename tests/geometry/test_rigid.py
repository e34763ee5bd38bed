"""Kabsch and RANSAC rigid fits: exact recovery, outliers, degenerate inputs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sga.geometry.rigid import apply, kabsch, ransac_rigid
from sga.metrics.registration import rre_deg, rte_m


def _random_T(seed: int, max_t: float = 5.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()  # pitch/roll too
    T[:3, 3] = rng.uniform(-max_t, max_t, 3)
    return T


@pytest.mark.parametrize("seed", range(5))
def test_kabsch_recovers_a_random_transform_exactly(seed):
    rng = np.random.default_rng(seed)
    src = rng.uniform(-4, 4, (20, 3))
    T = _random_T(seed)
    est = kabsch(src, apply(T, src))
    np.testing.assert_allclose(est, T, atol=1e-10)
    assert np.isclose(np.linalg.det(est[:3, :3]), 1.0)


def test_kabsch_never_returns_a_reflection():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(10, 3))
    mirrored = src * np.array([1.0, 1.0, -1.0])  # best orthogonal fit: a reflection
    est = kabsch(src, mirrored)
    assert np.isclose(np.linalg.det(est[:3, :3]), 1.0)


def test_kabsch_weights_ignore_zero_weight_outliers():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(8, 3))
    T = _random_T(1)
    dst = apply(T, src)
    dst[0] += 10.0
    w = np.ones(8)
    w[0] = 0.0
    np.testing.assert_allclose(kabsch(src, dst, w), T, atol=1e-10)


@pytest.mark.parametrize("seed", range(3))
def test_ransac_finds_the_transform_among_60_percent_outliers(seed):
    rng = np.random.default_rng(seed)
    src = rng.uniform(0, 8, (40, 3))
    T = _random_T(seed)
    dst = apply(T, src) + rng.normal(scale=0.01, size=(40, 3))
    bad = rng.random(40) < 0.6
    dst[bad] = rng.uniform(-8, 8, (bad.sum(), 3))
    fit = ransac_rigid(src, dst, threshold=0.1, iterations=2000, seed=seed)
    assert rre_deg(fit.transformation, T) < 0.5
    assert rte_m(fit.transformation, T) < 0.05
    assert not fit.inliers[bad].any()
    assert fit.inliers[~bad].mean() > 0.95
    assert fit.rmse < 0.03


def test_ransac_with_fewer_than_three_points_or_collinear_ones():
    fit = ransac_rigid(np.zeros((2, 3)), np.zeros((2, 3)))
    assert fit.num_inliers == 0 and np.array_equal(fit.transformation, np.eye(4))
    line = np.stack([np.arange(5.0), np.zeros(5), np.zeros(5)], axis=1)
    fit = ransac_rigid(line, line + 1)
    assert fit.num_inliers == 0  # every minimal sample degenerate


@pytest.mark.parametrize("upright", [False, True])
def test_the_batched_fit_is_each_sets_own(upright):
    """Sets of 3-12 points, padded with zero weights, fit at once as alone
    (noisy targets, planar and mirrored sets among them)."""
    from sga.geometry.rigid import kabsch_batch, kabsch_upright, random_rigid

    rng = np.random.default_rng(5)
    fit = kabsch_upright if upright else kabsch
    k, most = 60, 12
    src, tgt, w = np.zeros((k, most, 3)), np.zeros((k, most, 3)), np.zeros((k, most))
    want = []
    for i in range(k):
        n = int(rng.integers(3, most + 1))
        s = rng.normal(size=(n, 3)) * (1, 1, 0 if i % 7 == 0 else 1)  # some planar
        t = (
            s[:, ::-1] if i % 11 == 0 else s @ random_rigid(rng, 180.0, 1.0)[:3, :3].T
        )  # mirrored
        t = t + rng.normal(scale=0.05, size=t.shape) + rng.normal(size=3)
        weights = rng.uniform(0.1, 2.0, n)
        src[i, :n], tgt[i, :n], w[i, :n] = s, t, weights
        want.append(fit(s, t, weights))
    np.testing.assert_allclose(
        kabsch_batch(src, tgt, w, upright), np.stack(want), atol=1e-9
    )
