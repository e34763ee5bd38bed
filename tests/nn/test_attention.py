"""LightGlue attention blocks: masks, padding invariance, permutation equivariance,
the symmetry of bidirectional cross-attention."""

from __future__ import annotations

import torch

from sga.nn.attention import CrossBlock, SelfBlock, key_mask
from sga.nn.positional import LearnableFourierPositionalEncoding


def test_key_mask_lets_an_empty_sample_attend_everywhere_and_flags_it():
    mask = torch.tensor([[True, False, True], [False, False, False]])
    allowed, has = key_mask(mask)
    assert allowed.shape == (2, 1, 1, 3)
    assert allowed[0, 0, 0].tolist() == [True, False, True]
    assert allowed[1].all() and has.tolist() == [True, False]
    assert key_mask(None) == (None, None)


def _pad(x, extra):  # noqa: ANN001
    return torch.cat([x, torch.randn(x.shape[0], extra, x.shape[2])], dim=1)


def test_self_block_ignores_padding_and_is_permutation_equivariant():
    torch.manual_seed(0)
    blk = SelfBlock(16, 4).eval()
    pe = LearnableFourierPositionalEncoding(3, 4)
    x0, x1 = torch.randn(1, 5, 16), torch.randn(1, 7, 16)
    p0, p1 = torch.randn(1, 5, 3), torch.randn(1, 7, 3)
    with torch.no_grad():
        y0, y1 = blk(x0, x1, pe(p0), pe(p1))
        # padding graph 0 with 3 masked tokens changes nothing for the real ones
        m0 = torch.tensor([[True] * 5 + [False] * 3])
        z0, z1 = blk(_pad(x0, 3), x1, pe(_pad(p0, 3)), pe(p1), key_mask(m0)[0], None)
        torch.testing.assert_close(z0[:, :5], y0, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(z1, y1, atol=1e-5, rtol=1e-5)
        # permuting the nodes of graph 1 permutes its outputs
        perm = torch.randperm(7)
        w0, w1 = blk(x0, x1[:, perm], pe(p0), pe(p1[:, perm]))
        torch.testing.assert_close(w1, y1[:, perm], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(w0, y0, atol=1e-5, rtol=1e-5)


def test_cross_block_is_symmetric_and_ignores_padding():
    torch.manual_seed(1)
    blk = CrossBlock(16, 4).eval()
    x0, x1 = torch.randn(1, 4, 16), torch.randn(1, 6, 16)
    with torch.no_grad():
        y0, y1 = blk(x0, x1)
        s1, s0 = blk(x1, x0)  # shared weights, messages both ways
        torch.testing.assert_close(s0, y0, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(s1, y1, atol=1e-5, rtol=1e-5)
        m1 = torch.tensor([[True] * 6 + [False] * 2])
        mask1, has1 = key_mask(m1)
        z0, z1 = blk(x0, _pad(x1, 2), None, mask1, None, has1)
        torch.testing.assert_close(z0, y0, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(z1[:, :6], y1, atol=1e-5, rtol=1e-5)


def test_cross_block_leaves_a_graph_whose_partner_is_empty_unchanged():
    """No cross update at all (as LightGlue3D does for a pair matched alone);
    the other pair of the batch is updated."""
    torch.manual_seed(2)
    blk = CrossBlock(8, 2).eval()
    x0, x1 = torch.randn(2, 3, 8), torch.randn(2, 2, 8)
    mask1, has1 = key_mask(torch.tensor([[False, False], [True, True]]))
    with torch.no_grad():
        y0, _ = blk(x0, x1, None, mask1, None, has1)
        alone, _ = blk(x0[1:], x1[1:])
    torch.testing.assert_close(y0[0], x0[0], atol=0, rtol=0)
    torch.testing.assert_close(y0[1:], alone, atol=1e-6, rtol=1e-6)
    assert not torch.allclose(y0[1], x0[1])
