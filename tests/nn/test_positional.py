"""Positional encodings: the sinusoid by hand, rotary tables as rotations."""

from __future__ import annotations

import math

import pytest
import torch

from sga.nn.positional import (
    LearnableFourierPositionalEncoding,
    SinusoidalEncoding,
    apply_rotary,
    sinusoidal_encoding,
)


def test_sinusoid_equals_the_formula():
    x = torch.tensor([0.0, 0.37, 2.5], dtype=torch.float64)
    dim, scale, period = 6, 10.0, 1000.0
    got = sinusoidal_encoding(x, dim, scale, period)
    for a, v in enumerate(x.tolist()):
        for i in range(dim // 2):
            w = period ** (-i / (dim // 2))
            assert got[a, i].item() == pytest.approx(math.sin(v * scale * w))
            assert got[a, dim // 2 + i].item() == pytest.approx(math.cos(v * scale * w))
    enc = SinusoidalEncoding(dim, scale, period)
    assert torch.equal(enc(x), got) and "dim=6" in repr(enc)
    with pytest.raises(ValueError, match="even"):
        SinusoidalEncoding(5)


def test_rotary_table_rotates_channel_pairs_and_keeps_norms():
    torch.manual_seed(0)
    enc = LearnableFourierPositionalEncoding(3, 8, gamma=0.5).double()
    pos = torch.randn(2, 5, 3, dtype=torch.float64)
    table = enc(pos)
    assert table.shape == (2, 2, 1, 5, 8)
    t = torch.randn(2, 3, 5, 8, dtype=torch.float64)  # [B, H, N, Dh]
    r = apply_rotary(table, t)
    pairs = lambda a: a.unflatten(-1, (-1, 2)).norm(dim=-1)  # noqa: E731
    torch.testing.assert_close(pairs(r), pairs(t))


def test_rotary_scores_depend_on_position_differences_only():
    """q_i . k_j after rotation is unchanged when every position moves by c."""
    torch.manual_seed(1)
    enc = LearnableFourierPositionalEncoding(3, 16).double()
    pos = torch.randn(1, 6, 3, dtype=torch.float64)
    q, k = torch.randn(2, 1, 2, 6, 16, dtype=torch.float64)

    def scores(p):
        tab = enc(p)
        return apply_rotary(tab, q) @ apply_rotary(tab, k).transpose(-1, -2)

    shift = torch.tensor([3.0, -1.5, 0.7], dtype=torch.float64)
    torch.testing.assert_close(scores(pos), scores(pos + shift))
