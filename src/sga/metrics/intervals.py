"""Confidence intervals over seeds: Student's t (scipy's quantile, any size)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.stats import t as student_t

LEVEL = 0.95  # two-sided confidence level of the reported intervals


def t_interval(
    values: Sequence[float], level: float = LEVEL
) -> tuple[float, float, float]:
    """`(mean, lo, hi)`: the two-sided Student-t interval of the mean of `values`.

    The half-width is ``t.ppf((1 + level) / 2, n - 1) * s / sqrt(n)`` with the
    sample standard deviation `s` (ddof 1); one value gives `(x, x, x)`.

    Raises:
        ValueError: no values, a non-finite value, or `level` outside (0, 1).
    """
    a = np.asarray(values, dtype=np.float64).ravel()
    if a.size == 0 or not np.isfinite(a).all():
        raise ValueError(f"t_interval needs finite values, got {values!r}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    mean = float(a.mean())
    if a.size == 1:
        return mean, mean, mean
    q = float(student_t.ppf((1.0 + level) / 2.0, a.size - 1))
    half = q * float(a.std(ddof=1)) / math.sqrt(a.size)
    return mean, mean - half, mean + half


def format_interval(values: Sequence[float], level: float = LEVEL) -> str:
    """`mean [lo, hi]` to three decimals (the mean alone for one value)."""
    mean, lo, hi = t_interval(values, level)
    if len(np.asarray(values).ravel()) < 2:
        return f"{mean:.3f}"
    return f"{mean:.3f} [{lo:.3f}, {hi:.3f}]"
