"""allocate(): one dispatch by name with the paper's defaults."""

from __future__ import annotations

import inspect

import pytest
import torch

from _paper import mcf_parameters, mnn_thresholds
from sga.allocators import allocate, mcf, mnn
from sga.allocators.dispatch import ALLOCATORS, DEFAULT_PARAMS
from sga.allocators.nearest import MNN_THRESHOLD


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
    """The defaults are the values the paper's appendix states, read from its text:
    MCF's tau, K, C_unmatched, lambda and iterations, and H's MNN threshold."""
    paper = mcf_parameters()
    assert ALLOCATORS == ("mnn", "mcf")
    assert DEFAULT_PARAMS["mcf"] == {k: paper[k] for k in ("tau", "c_unmatched", "lam")}
    sig = inspect.signature(mcf).parameters
    assert (
        sig["k"].default == paper["k"] and sig["max_iter"].default == paper["max_iter"]
    )
    assert DEFAULT_PARAMS["mnn"] == {"threshold": mnn_thresholds()["H"]}
    s, p0, p1 = _problem()
    with pytest.raises(ValueError, match="unknown allocator"):
        allocate("hungarian", s, p0, p1)
