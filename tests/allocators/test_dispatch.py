"""allocate(): one dispatch by name with the paper's defaults."""

from __future__ import annotations

import pytest
import torch

from sga.allocators import allocate, mcf, mnn
from sga.allocators.dispatch import ALLOCATORS, DEFAULT_PARAMS
from sga.allocators.nearest import MNN_THRESHOLD
from sga.allocators.problem import C_UNMATCHED, LAM, TAU


def _problem(seed: int = 0):  # noqa: ANN202
    g = torch.Generator().manual_seed(seed)
    s = torch.rand(2, 6, 8, generator=g) ** 4
    s = s / s.sum(2, keepdim=True)
    return s, torch.rand(2, 5, 3, generator=g), torch.rand(2, 7, 3, generator=g)


def test_allocate_equals_the_allocators_called_directly():
    s, p0, p1 = _problem()
    assert torch.equal(allocate("mnn", s, p0, p1), mnn(s, MNN_THRESHOLD))
    assert torch.equal(allocate("mnn", s, p0, p1, threshold=0.05), mnn(s, 0.05))
    assert torch.equal(allocate("mcf", s, p0, p1), mcf(s, p0, p1))
    assert torch.equal(
        allocate("mcf", s, p0, p1, tau=0.05, lam=0.0), mcf(s, p0, p1, tau=0.05, lam=0)
    )


def test_defaults_are_the_papers_and_unknown_names_fail():
    assert ALLOCATORS == ("mnn", "mcf")
    assert DEFAULT_PARAMS["mnn"] == {"threshold": 0.2} == {"threshold": MNN_THRESHOLD}
    assert DEFAULT_PARAMS["mcf"] == {"tau": TAU, "c_unmatched": C_UNMATCHED, "lam": LAM}
    assert (TAU, C_UNMATCHED, LAM) == (0.3, 2.0, 1.0)
    s, p0, p1 = _problem()
    with pytest.raises(ValueError, match="unknown allocator"):
        allocate("hungarian", s, p0, p1)
