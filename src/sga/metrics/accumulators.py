"""The matching metrics accumulated over batches and processes: a torchmetrics
`Metric` of the per-sample values of :mod:`sga.metrics.matching` (its module
docstring defines them). B: pairs, M: nodes of graph 0.
"""

from __future__ import annotations

from typing import Any

import torch
from torchmetrics import Metric

from sga.metrics.matching import (
    COUNTS,
    DEFAULT_EMPTY,
    METRICS,
    check_empty,
    matching_metrics_per_sample,
)


class MatchingMetrics(Metric):
    """Paper metrics averaged over samples, DDP-correct (sums of per-sample values).

    ``compute()`` returns ``accuracy``, ``precision``, ``recall``, ``f1``,
    ``recall_strict``, their ``m2o_`` versions, ``n_samples``, ``m2o_n_samples``,
    ``n_scored`` (samples in the P/R/F1 means: fewer than ``n_samples`` under
    ``empty="skip"``) and the total counts ``tp``, ``fp``, ``fn``, ``tn`` (NaN
    means when no sample was seen). Definitions and the conventions: module
    docstring.

    Args:
        zero_division: value of a per-sample ratio with an empty denominator.
        empty: convention for samples with nothing to find and nothing predicted
            (:data:`EMPTY`; default :data:`DEFAULT_EMPTY`).
        **kwargs: passed to :class:`torchmetrics.Metric`.
    """

    is_differentiable = False
    higher_is_better = True
    full_state_update = False

    def __init__(
        self, zero_division: float = 1.0, empty: str = DEFAULT_EMPTY, **kwargs: Any
    ) -> None:
        super().__init__(**kwargs)
        self.zero_division = zero_division
        self.empty = check_empty(empty)
        for prefix in ("", "m2o_"):
            for name in METRICS:
                self.add_state(
                    f"sum_{prefix}{name}",
                    torch.tensor(0.0, dtype=torch.float64),
                    dist_reduce_fx="sum",
                )
                self.add_state(
                    f"cnt_{prefix}{name}", torch.tensor(0), dist_reduce_fx="sum"
                )
            self.add_state(f"{prefix}n_samples", torch.tensor(0), dist_reduce_fx="sum")
        for name in COUNTS:
            self.add_state(f"total_{name}", torch.tensor(0), dist_reduce_fx="sum")

    def update(
        self, pred0: torch.Tensor, gt0: torch.Tensor, mask0: torch.Tensor | None = None
    ) -> None:
        """Add a batch: `pred0`, `gt0` `[B, M]` long (-1 = none), `mask0` `[B, M]`."""
        per = matching_metrics_per_sample(
            pred0, gt0, mask0, self.zero_division, self.empty
        )
        for prefix, ok in (("", per["n_nodes"] > 0), ("m2o_", per["n_m2o"] > 0)):
            for name in METRICS:
                v = per[prefix + name][ok]
                v = v[~v.isnan()]
                for key, add in (
                    (f"sum_{prefix}{name}", v.sum()),
                    (f"cnt_{prefix}{name}", v.numel()),
                ):
                    setattr(
                        self,
                        key,
                        getattr(self, key)
                        + torch.as_tensor(add).to(getattr(self, key)),
                    )
            key = f"{prefix}n_samples"
            setattr(self, key, getattr(self, key) + ok.sum().to(getattr(self, key)))
        for name in COUNTS:
            key = f"total_{name}"
            setattr(
                self, key, getattr(self, key) + per[name].sum().to(getattr(self, key))
            )

    def compute(self) -> dict[str, torch.Tensor]:
        """Sample averages and counts."""
        out: dict[str, torch.Tensor] = {}
        for prefix in ("", "m2o_"):
            for name in METRICS:
                total = getattr(self, f"sum_{prefix}{name}")
                n = getattr(self, f"cnt_{prefix}{name}")
                out[prefix + name] = total / n if n > 0 else total * float("nan")
            out[f"{prefix}n_samples"] = getattr(self, f"{prefix}n_samples")
        out["n_scored"] = self.cnt_f1
        for name in COUNTS:
            out[name] = getattr(self, f"total_{name}")
        return out
