"""Dense views of flat PyG batches: `to_dense` against a loop over the graphs."""

from __future__ import annotations

import torch

from sga.data.pair import to_dense


def _reference(x, counts, fill):  # noqa: ANN001, ANN202
    """Graph by graph: rows in order, the rest `fill`, mask True on real rows."""
    b, nmax = len(counts), max(counts, default=0)
    out = torch.full((b, nmax, *x.shape[1:]), fill, dtype=x.dtype)
    mask = torch.zeros(b, nmax, dtype=torch.bool)
    start = 0
    for i, n in enumerate(counts):
        out[i, :n] = x[start : start + n]
        mask[i, :n] = True
        start += n
    return out, mask


def test_to_dense_equals_a_loop_over_the_graphs_and_takes_empty_batches():
    g = torch.Generator().manual_seed(0)
    for _ in range(200):
        b = int(torch.randint(0, 5, (1,), generator=g))
        counts = torch.randint(0, 6, (b,), generator=g)
        ptr = torch.zeros(b + 1, dtype=torch.long)
        ptr[1:] = counts.cumsum(0)
        n = int(ptr[-1])
        index = torch.repeat_interleave(torch.arange(b), counts)
        for x, fill in (
            (torch.randn(n, 3, generator=g), 0.0),
            (torch.randint(-1, 5, (n,), generator=g), -1),
            (torch.rand(n, generator=g) > 0.5, False),
        ):
            got, got_mask = to_dense(x, index, ptr, fill)
            want, want_mask = _reference(x, counts.tolist(), fill)
            assert got.dtype == x.dtype and torch.equal(got, want)
            assert torch.equal(got_mask, want_mask)
