"""Packed real tokens (Tokens): the blocks on a padded batch equal the blocks on
each pair alone, and packing round-trips."""

from __future__ import annotations

import torch

from sga.models import LightGlue3D
from sga.nn.attention import Tokens


def test_pack_pad_round_trip_and_padding_is_zero() -> None:
    mask0 = torch.tensor([[True, True, False], [True, False, False]])
    mask1 = torch.tensor([[True, False], [True, True]])
    x0, x1 = torch.randn(2, 3, 4), torch.randn(2, 2, 4)
    t = Tokens.of(mask0, mask1)
    packed = t.pack(x0, x1)
    assert packed.shape == (3 + 3, 4) and t.count0 == 3
    p0, p1 = t.pad(packed)
    assert torch.equal(p0[mask0], x0[mask0]) and torch.equal(p1[mask1], x1[mask1])
    assert not p0[~mask0].any() and not p1[~mask1].any()
    full = Tokens.of(
        torch.ones(2, 3, dtype=torch.bool), torch.ones(2, 2, dtype=torch.bool)
    )
    assert full.index0 is None and torch.equal(full.pad(full.pack(x0, x1))[0], x0)


def test_padded_batch_equals_pairs_alone_forward_and_backward() -> None:
    torch.manual_seed(0)
    lg = LightGlue3D(32, layers=2, heads=2).double().train()
    sizes = [(3, 5), (1, 2), (4, 4)]
    m, n = max(s[0] for s in sizes), max(s[1] for s in sizes)
    d0, d1 = torch.randn(3, m, 32).double(), torch.randn(3, n, 32).double()
    p0, p1 = torch.randn(3, m, 3).double(), torch.randn(3, n, 3).double()
    mask0 = torch.tensor([[i < a for i in range(m)] for a, _ in sizes])
    mask1 = torch.tensor([[j < c for j in range(n)] for _, c in sizes])
    d0.requires_grad_(True)
    out = lg(d0, d1, p0, p1, mask0, mask1)
    la = out["log_assignment"]
    (
        la[:, :-1, :-1].masked_fill(~(mask0[:, :, None] & mask1[:, None]), 0).sum()
    ).backward()
    grad = d0.grad.clone()
    for k, (a, c) in enumerate(sizes):
        x0 = d0[k : k + 1, :a].detach().clone().requires_grad_(True)
        one = lg(x0, d1[k : k + 1, :c], p0[k : k + 1, :a], p1[k : k + 1, :c])
        ref = one["log_assignment"][0]
        torch.testing.assert_close(la[k, :a, :c], ref[:a, :c], atol=1e-10, rtol=0)
        torch.testing.assert_close(la[k, :a, -1], ref[:a, -1], atol=1e-10, rtol=0)
        ref[:a, :c].sum().backward()
        torch.testing.assert_close(grad[k, :a], x0.grad[0], atol=1e-10, rtol=0)
    assert not grad[~mask0].any()  # padding gets no gradient


def test_a_subset_of_packed_rows_is_packed_in_its_layout() -> None:
    mask0 = torch.tensor([[True, True, False], [True, False, False]])
    mask1 = torch.tensor([[True, False], [True, True]])
    x0, x1 = torch.randn(2, 3, 4), torch.randn(2, 2, 4)
    for t in (Tokens.of(mask0, mask1), Tokens.of(mask0 | True, mask1 | True)):
        packed = t.pack(x0, x1)
        keep = torch.arange(packed.shape[0]) % 2 == 0
        sub = t.subset(keep)
        k0, k1 = sub.masks()
        r0, r1 = t.masks()
        assert not (k0 & ~r0).any() and not (k1 & ~r1).any()
        assert int(k0.sum() + k1.sum()) == int(keep.sum())
        p0, p1 = sub.pad(packed[keep])
        assert torch.equal(p0[k0], x0[k0]) and torch.equal(p1[k1], x1[k1])
        assert not p0[~k0].any() and not p1[~k1].any()
