"""The SG-Reg-style matching head: log-space optimal transport with dustbins."""

from __future__ import annotations

import math

import pytest
import torch

from sga.models import LOG_ZERO, OptimalTransportMatcher, log_optimal_transport


def _reference(scores: torch.Tensor, alpha: float, iters: int) -> torch.Tensor:
    """SuperGlue's Sinkhorn written plainly in probability space (float64), for
    one pair without padding: [m+1, n+1] assignment scores (corner excluded)."""
    m, n = scores.shape
    k = torch.full((m + 1, n + 1), math.exp(alpha), dtype=torch.float64)
    k[:m, :n] = scores.double().exp()
    mu = torch.tensor([1.0] * m + [float(n)], dtype=torch.float64) / (m + n)
    nu = torch.tensor([1.0] * n + [float(m)], dtype=torch.float64) / (m + n)
    a, b = (
        torch.ones(m + 1, dtype=torch.float64),
        torch.ones(n + 1, dtype=torch.float64),
    )
    for _ in range(iters):
        a = mu / (k @ b)
        b = nu / (k.T @ a)
    p = a[:, None] * k * b[None, :] * (m + n)
    p[m, n] = 0.0
    return p


def test_equals_a_plain_sinkhorn_reference():
    g = torch.Generator().manual_seed(0)
    s = torch.randn(5, 7, generator=g) * 3
    got = log_optimal_transport(
        s[None],
        torch.tensor(0.7),
        torch.ones(1, 5, dtype=torch.bool),
        torch.ones(1, 7, dtype=torch.bool),
        50,
    )[0].exp()
    assert torch.allclose(got.double(), _reference(s, 0.7, 50), atol=1e-5)


def test_marginals_scores_and_padding():
    g = torch.Generator().manual_seed(1)
    s = torch.randn(3, 6, 8, generator=g) * 4
    mask0 = torch.tensor([[1] * 6, [1] * 4 + [0] * 2, [1] * 2 + [0] * 4]).bool()
    mask1 = torch.tensor([[1] * 8, [1] * 5 + [0] * 3, [1] * 8]).bool()
    la = log_optimal_transport(s, torch.tensor(1.0), mask0, mask1, 100)
    p = la.exp()
    assert torch.isfinite(la).all() and (p <= 1 + 1e-5).all()
    for b in range(3):
        m, n = int(mask0[b].sum()), int(mask1[b].sum())
        sub = p[b, list(range(m)) + [6], :][:, list(range(n)) + [8]]
        cols = sub[:, :n].sum(0)  # the columns' update is the last: exact
        assert torch.allclose(cols, torch.ones(n), atol=1e-5)
        assert torch.allclose(sub[:m].sum(1), torch.ones(m), atol=1e-3)
        # padded rows, columns and the corner are LOG_ZERO
        assert (la[b, m:6] == LOG_ZERO).all() and (la[b, :, n:8] == LOG_ZERO).all()
        assert la[b, 6, 8] == LOG_ZERO
        # a padded pair equals the same pair alone
        alone = log_optimal_transport(
            s[b : b + 1, :m, :n],
            torch.tensor(1.0),
            torch.ones(1, m, dtype=torch.bool),
            torch.ones(1, n, dtype=torch.bool),
            100,
        )[0]
        want = la[b, list(range(m)) + [6], :][:, list(range(n)) + [8]]
        assert torch.allclose(want, alone, atol=1e-4)


def test_an_empty_graph_sends_every_node_of_the_other_to_its_dustbin():
    la = log_optimal_transport(
        torch.zeros(1, 0, 4),
        torch.tensor(1.0),
        torch.zeros(1, 0, dtype=torch.bool),
        torch.ones(1, 4, dtype=torch.bool),
        10,
    )
    assert la.shape == (1, 1, 5)
    assert torch.allclose(la[0, 0, :4].exp(), torch.ones(4), atol=1e-6)


def test_a_dominant_score_is_a_match_and_low_scores_go_to_the_dustbins():
    s = torch.full((1, 3, 3), -5.0)
    s[0, 0, 1] = 8.0  # one clear match, the rest unmatched
    la = log_optimal_transport(
        s,
        torch.tensor(0.0),
        torch.ones(1, 3, dtype=torch.bool),
        torch.ones(1, 3, dtype=torch.bool),
        100,
    )
    p = la[0].exp()
    assert p[0, 1] > 0.95 and p[1, 3] > 0.9 and p[2, 3] > 0.9 and p[3, 0] > 0.9


def test_matcher_trains_its_dustbin_and_projection():
    torch.manual_seed(0)
    mt = OptimalTransportMatcher(dim=16, iters=20)
    d0, d1 = torch.randn(2, 5, 16), torch.randn(2, 6, 16)
    mask1 = torch.ones(2, 6, dtype=torch.bool)
    mask1[1, 4:] = False
    out = mt(d0, d1, mask0=None, mask1=mask1)
    assert out["log_assignment"].shape == (2, 6, 7)
    assert ((out["matchability1"] >= 0) & (out["matchability1"] <= 1 + 1e-6)).all()
    assert (out["matchability1"][1, 4:] == 0).all()
    loss = -out["log_assignment"][:, :5, :6].diagonal(dim1=1, dim2=2).sum()
    loss.backward()
    assert mt.bin_score.grad is not None and torch.isfinite(mt.bin_score.grad)
    assert mt.final_proj.weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="width"):
        mt(torch.randn(1, 2, 8), torch.randn(1, 2, 8))
    with pytest.raises(ValueError, match="iters"):
        OptimalTransportMatcher(dim=16, iters=0)
