"""PCA boxes, instance cleaning, voxel IoU and NYU40 names on hand-made clouds."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sga.data import DataError
from sga.data.scene_graph import quat_to_matrix
from sga.geometry.instance_geometry import (
    clean_instance,
    largest_cluster,
    pca_obb,
    voxel_iou,
)
from sga.geometry.labels import NYU40_NAMES, instance_names


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 2] = -q[:, 2]
    return q


def test_pca_obb_recovers_rotated_box() -> None:
    rng = np.random.default_rng(0)
    size = np.array([2.0, 1.0, 0.4])
    local = (rng.random((20000, 3)) - 0.5) * size
    R, c = _rotation(rng), np.array([1.0, -2.0, 0.5])
    box = pca_obb(local @ R.T + c)
    np.testing.assert_allclose(box.size, size, atol=0.01)
    np.testing.assert_allclose(box.centre, c, atol=0.01)
    # box axes equal the true axes up to sign
    np.testing.assert_allclose(np.abs(box.rotation.T @ R), np.eye(3), atol=0.01)
    assert np.linalg.det(box.rotation) == pytest.approx(1.0)
    Rq = quat_to_matrix(torch.from_numpy(box.quat)).numpy()
    np.testing.assert_allclose(Rq, box.rotation, atol=1e-6)


def test_pca_obb_degenerate_inputs() -> None:
    with pytest.raises(DataError, match="box needs"):
        pca_obb(np.zeros((3, 3)))
    line = np.outer(np.linspace(0, 1, 50), [1.0, 2.0, 3.0])
    with pytest.raises(DataError, match="collinear"):
        pca_obb(line)
    with pytest.raises(DataError, match="collinear"):
        pca_obb(np.ones((10, 3)))
    with pytest.raises(DataError, match="NaN"):
        pca_obb(np.full((10, 3), np.nan))
    rng = np.random.default_rng(1)
    plane = np.c_[rng.random((200, 2)), np.zeros(200)]
    box = pca_obb(plane, min_extent=0.02)
    assert box.size[2] == pytest.approx(0.02)
    assert box.size[:2].min() > 0.9


def test_cleaning_keeps_largest_cluster_and_drops_outliers() -> None:
    rng = np.random.default_rng(2)
    big = rng.random((2000, 3)) * 0.5
    small = rng.random((100, 3)) * 0.1 + 3.0
    kept = largest_cluster(np.r_[big, small], eps=0.1)
    assert len(kept) == 2000 and kept.max() < 1.0
    cleaned = clean_instance(np.r_[big, small], voxel=0.05)
    assert cleaned.max() < 1.0
    assert len(cleaned) <= 11**3  # at most one point per 5 cm voxel


def test_voxel_iou_hand_computed() -> None:
    a = np.array([[0.01, 0.01, 0.01], [0.11, 0.01, 0.01]])  # voxels (0,0,0),(1,0,0)
    b = np.array([[0.12, 0.02, 0.02], [0.21, 0.01, 0.01], [0.25, 0.01, 0.01]])
    assert voxel_iou(a, b, voxel=0.1) == pytest.approx(1 / 3)
    assert voxel_iou(a, a, voxel=0.1) == 1.0
    assert voxel_iou(a, b + 10, voxel=0.1) == 0.0


def test_instance_names_majority() -> None:
    ins = np.array([0, 1, 1, 1, 2, 2])
    sem = np.array([1, 5, 5, 7, 3, 3])
    assert instance_names(ins, sem) == {1: "chair", 2: "cabinet"}
    assert NYU40_NAMES[24] == "refridgerator" and len(NYU40_NAMES) == 41
    with pytest.raises(DataError):
        instance_names(ins, np.full(6, 41))
