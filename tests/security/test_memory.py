"""Bounded memory on large graphs: the block-wise / tree-based steps equal their
dense definitions, and two 10,000-node graphs align zero-shot in under 1 GB."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import sga.data.scene_graph as sg
from sga.geometry.rigid import apply
from sga.geometry.verification import reassociate

REPO = Path(__file__).resolve().parents[2]


def _dense_reassociate(moved, pos1, radius, sim, min_similarity):
    """The dense definition: argmin over j of the gated distance (lowest j wins)."""
    if len(moved) == 0 or len(pos1) == 0:
        return np.full(len(moved), -1), np.full(len(moved), np.nan)
    d = np.linalg.norm(moved[:, None, :] - pos1[None, :, :], axis=2)
    d = np.where((d <= radius[:, None]) & (sim >= min_similarity), d, np.inf)
    j = d.argmin(axis=1)
    ok = np.isfinite(d[np.arange(len(moved)), j])
    out = np.where(ok, j, -1)
    return out, np.where(ok, d[np.arange(len(moved)), j], np.nan)


def test_tree_reassociation_equals_the_dense_definition():
    rng = np.random.default_rng(0)
    for trial in range(200):
        m, n = rng.integers(0, 30, size=2)
        grid = trial % 2 == 0  # integer grid: many exact distance ties
        pos0 = rng.integers(0, 4, (m, 3)).astype(float) if grid else rng.random((m, 3))
        pos1 = rng.integers(0, 4, (n, 3)).astype(float) if grid else rng.random((n, 3))
        T = np.eye(4)
        T[:3, 3] = rng.integers(-1, 2, 3) if grid else rng.normal(size=3) * 0.1
        sim = rng.random((m, n)).astype(np.float32)
        radius = rng.choice([0.3, 1.0, 1.5], size=m)  # each node its own
        moved = apply(T, pos0)
        got = reassociate(moved, pos1, radius, sim, 0.3)
        want = _dense_reassociate(moved, pos1, radius, sim, 0.3)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_allclose(got[1], want[1], equal_nan=True)


def test_block_wise_knn_edges_equal_one_block(monkeypatch):
    rng = np.random.default_rng(1)
    pos = torch.from_numpy(rng.integers(0, 5, (300, 3)).astype(float))  # ties
    whole = sg.knn_edges(pos, k=4, max_dist=2.5)
    monkeypatch.setattr(sg, "_KNN_BLOCK", 7 * 300)  # 7 centres per block
    assert torch.equal(sg.knn_edges(pos, k=4, max_dist=2.5), whole)
    monkeypatch.setattr(sg, "_KNN_BLOCK", 1)
    assert torch.equal(sg.knn_edges(pos, k=4, max_dist=2.5), whole)


@pytest.mark.slow  # 19 s on two cores
def test_two_10k_node_graphs_align_zero_shot_in_under_1_gb():
    r = subprocess.run(
        [
            sys.executable,
            str(REPO / "bench" / "bench_memory.py"),
            "--nodes",
            "10000",
            "--zero-shot-only",
            "--no-save",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    row = json.loads(r.stdout.strip().splitlines()[-1])
    assert row["verified"] and row["correct_matches"] == 10_000
    assert row["peak_above_baseline_mb"] < 1024, row
