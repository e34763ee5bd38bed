"""Allocator by name. B: pairs, M/N: nodes of graph 0/1."""

from __future__ import annotations

import math
from collections.abc import Mapping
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


def allocator_params(config: Mapping[str, Any] | None) -> dict[str, dict[str, float]]:
    """Check a `{allocator: {param: value}}` config; complete it with the defaults.

    None means MNN alone. The order of `config` is kept (the first allocator is
    the primary one of a model); an allocator given as None or `{}` takes
    :data:`DEFAULT_PARAMS`.

    Raises:
        ValueError: an unknown allocator or parameter, or a value that is not a
            finite number, naming it.
    """
    if config is None:
        config = {"mnn": {}}
    if not isinstance(config, Mapping) or not config:
        raise ValueError(
            f"allocators must be a non-empty mapping {{name: params}}, got {config!r}"
        )
    out: dict[str, dict[str, float]] = {}
    for name, params in config.items():
        if name not in ALLOCATORS:
            raise ValueError(f"unknown allocator {name!r} (use one of {ALLOCATORS})")
        params = {} if params is None else params
        if not isinstance(params, Mapping):
            raise ValueError(f"allocators.{name} must be a mapping, got {params!r}")
        full = dict(DEFAULT_PARAMS[name])
        for k, v in params.items():
            if k not in full:
                raise ValueError(
                    f"allocators.{name}: unknown parameter {k!r} "
                    f"(parameters: {sorted(full)})"
                )
            if (
                isinstance(v, bool)
                or not isinstance(v, int | float)
                or not math.isfinite(v)
            ):
                raise ValueError(
                    f"allocators.{name}.{k} must be a finite number, got {v!r}"
                )
            full[k] = float(v)
        out[name] = full
    return out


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
