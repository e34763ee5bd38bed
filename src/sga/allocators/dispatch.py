"""Allocator by name. B: pairs, M/N: nodes of graph 0/1."""

from __future__ import annotations

from typing import Any

import torch

from sga.allocators.flow import mcf
from sga.allocators.nearest import MNN_THRESHOLD, mnn
from sga.allocators.problem import C_UNMATCHED, LAM, TAU

ALLOCATORS = ("mnn", "mcf")
# the tunable parameters of each allocator at the paper's values (appendix)
DEFAULT_PARAMS: dict[str, dict[str, float]] = {
    "mnn": {"threshold": MNN_THRESHOLD},
    "mcf": {"tau": TAU, "c_unmatched": C_UNMATCHED, "lam": LAM},
}


def allocate(
    name: str,
    scores: torch.Tensor,
    pos0: torch.Tensor,
    pos1: torch.Tensor,
    mask0: torch.Tensor | None = None,
    mask1: torch.Tensor | None = None,
    **params: Any,
) -> torch.Tensor:
    """Run allocator `name` on probabilities `[B, M+1, N+1]` (dustbin last).

    Args:
        name: "mnn" (params: `threshold`, default :data:`MNN_THRESHOLD`) or
            "mcf" (params: those of :func:`sga.allocators.mcf`).
        scores: match probabilities with dustbin.
        pos0: `[B, M, 3]`; pos1: `[B, N, 3]` (used by MCF's geometry penalty).
        mask0: `[B, M]`; mask1: `[B, N]` bool, True = real node.
        **params: allocator parameters.

    Returns:
        matches0 `[B, M]` long, -1 = unmatched.
    """
    if name == "mcf":
        return mcf(scores, pos0, pos1, mask0=mask0, mask1=mask1, **params)
    if name == "mnn":
        return mnn(scores, params.get("threshold", MNN_THRESHOLD), mask0, mask1)
    raise ValueError(f"unknown allocator {name!r} (use 'mnn' or 'mcf')")
