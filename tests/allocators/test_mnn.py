"""MNN allocator: mutual, one-to-one, threshold, masks, dustbin, empty graphs."""

from __future__ import annotations

import torch

from sga.allocators import mnn


def _with_dustbin(s: torch.Tensor, value: float = 0.9) -> torch.Tensor:
    """Append a dustbin row and column of constant (high) score."""
    b, m, n = s.shape
    out = torch.full((b, m + 1, n + 1), value)
    out[:, :m, :n] = s
    return out


def _dense_mnn(s: torch.Tensor, th: float) -> list[int]:
    """Loop reference of MNN on one [M, N] matrix (first index wins ties)."""
    m, n = s.shape
    out = []
    for i in range(m):
        j = max(range(n), key=lambda q: (s[i, q].item(), -q))
        i2 = max(range(m), key=lambda q: (s[q, j].item(), -q))
        out.append(j if i2 == i and s[i, j] > th else -1)
    return out


def test_hand_made_mutual_and_threshold() -> None:
    s = torch.tensor(
        [
            [0.9, 0.1, 0.0],  # 0 <-> 0 mutual
            [0.8, 0.3, 0.0],  # best col 0, but col 0 prefers row 0 -> none
            [0.0, 0.2, 0.15],  # best col 1, but col 1 prefers row 1 (.3) -> none
            [0.0, 0.0, 0.25],  # 3 <-> 2 mutual, .25
        ]
    )[None]
    assert mnn(s, 0.1, dustbin=False).tolist() == [[0, -1, -1, 2]]
    assert mnn(s, 0.25, dustbin=False).tolist() == [[0, -1, -1, -1]]  # strict >
    # the dustbin never takes part, even with the highest scores
    assert mnn(_with_dustbin(s), 0.1).tolist() == [[0, -1, -1, 2]]


def test_random_equals_loop_reference_and_is_one_to_one() -> None:
    g = torch.Generator().manual_seed(0)
    for _ in range(50):
        m, n = torch.randint(1, 9, (2,), generator=g).tolist()
        s = torch.rand(3, m, n, generator=g)
        s = (s * 4).round() / 4  # many ties
        out = mnn(s, 0.2, dustbin=False)
        for b in range(3):
            assert out[b].tolist() == _dense_mnn(s[b], 0.2)
            hit = out[b][out[b] >= 0]
            assert hit.unique().numel() == hit.numel()  # one-to-one
            for i, j in enumerate(out[b].tolist()):  # mutual
                if j >= 0:
                    assert s[b, i, j] == s[b, i].max() == s[b, :, j].max()


def test_masks_equal_cropped_problems() -> None:
    g = torch.Generator().manual_seed(1)
    s = torch.rand(2, 5, 6, generator=g)
    mask0 = torch.tensor([[1, 1, 1, 0, 0], [1, 1, 1, 1, 1]], dtype=torch.bool)
    mask1 = torch.tensor([[1, 1, 1, 1, 0, 0], [1, 1, 1, 0, 0, 0]], dtype=torch.bool)
    big = s.clone()
    big[0, 3:, :] = 10.0  # padding with huge scores must not matter
    big[0, :, 4:] = 10.0
    big[1, :, 3:] = 10.0
    out = mnn(big, 0.0, mask0, mask1, dustbin=False)
    assert out[0, :3].tolist() == mnn(s[:1, :3, :4], 0.0, dustbin=False)[0].tolist()
    assert out[0, 3:].tolist() == [-1, -1]
    assert out[1].tolist() == mnn(s[1:, :, :3], 0.0, dustbin=False)[0].tolist()


def test_empty_graphs_and_fully_masked_rows() -> None:
    assert mnn(torch.rand(2, 1, 5), 0.1).shape == (2, 0)  # M = 0 with dustbin
    assert mnn(torch.rand(2, 4, 1), 0.1).tolist() == [[-1] * 3] * 2  # N = 0
    s = torch.rand(1, 3, 3)
    out = mnn(s, -1.0, mask1=torch.zeros(1, 3, dtype=torch.bool), dustbin=False)
    assert out.tolist() == [[-1, -1, -1]]  # threshold below -inf check still holds
    assert mnn(s, 0.0).dtype == torch.long
