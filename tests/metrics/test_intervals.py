"""Student-t intervals: scipy's quantile at every size (no 1.96 fallback)."""

from __future__ import annotations

import math

import pytest

from sga.metrics.intervals import format_interval, t_interval


def test_quantiles_beyond_five_degrees_of_freedom() -> None:
    # 7 values, dof 6: t = 2.4469; 20 values, dof 19: t = 2.0930 (tables)
    for n, q in ((7, 2.4469), (20, 2.0930), (3, 4.3027)):
        values = [0.0, 1.0] * (n // 2) + [0.5] * (n % 2)
        mean, lo, hi = t_interval(values)
        s = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
        assert (hi - mean) == pytest.approx(q * s / math.sqrt(n), rel=1e-4)
        assert mean - lo == pytest.approx(hi - mean)


def test_hand_made_case_and_edge_cases() -> None:
    # 0.80, 0.82, 0.84: mean 0.82, s 0.02, half 4.3027 * 0.02 / sqrt(3) = 0.0497
    assert format_interval([0.80, 0.82, 0.84]) == "0.820 [0.770, 0.870]"
    assert format_interval([0.5]) == "0.500"
    assert t_interval([0.3, 0.3]) == (0.3, 0.3, 0.3)
    with pytest.raises(ValueError):
        t_interval([])
    with pytest.raises(ValueError):
        t_interval([0.1, float("nan")])
