"""The paper's plots: the radar's stated scales and the overlap curve."""

from __future__ import annotations

import math

import pytest

from sga.report.plots import (
    RADAR_COSTS,
    overlap_plot,
    radar_plot,
    radar_radius,
    radar_scales,
)


def _row(acc: float, f1: float, ms: float) -> dict:
    return {"metrics": {"accuracy": acc, "f1": f1, "ms_per_pair": ms}}


def test_close_costs_get_a_range_that_does_not_magnify_them():
    """The issue's case: 1.99 vs 2.03 ms used to become 0.95 vs 0.1."""
    (lo, hi) = radar_scales({"ms_per_pair": [1.99, 2.03]})["ms_per_pair"]
    assert (lo, hi) == (1.0, 5.0)
    r = [radar_radius(v, lo, hi) for v in (1.99, 2.03)]
    assert r[0] > r[1] and r[0] - r[1] < 0.02


@pytest.mark.parametrize(
    "vals,want",
    [
        ([1.4, 557.0], (1.0, 1000.0)),  # the demo vs the paper's H (M params)
        ([314.0], (100.0, 1000.0)),  # one run: [v / 2, 2 v], rounded outwards
        ([0.03, 0.2], (0.02, 0.2)),
        ([1.0, 2.0], (0.5, 5.0)),  # within a factor of 4: widened
        ([5.0, 100.0], (5.0, 100.0)),  # 1-2-5 bounds are kept as they are
    ],
)
def test_scales_are_1_2_5_bounds_around_the_runs(vals, want):
    lo, hi = radar_scales({"x": vals})["x"]
    assert (lo, hi) == pytest.approx(want)
    assert lo <= min(vals) and max(vals) <= hi and hi >= 4 * lo
    for b in (lo, hi):
        m = b / 10 ** math.floor(math.log10(b) + 1e-9)
        assert any(math.isclose(m, n) for n in (1, 2, 5))


def test_unmeasured_costs_get_no_range():
    assert radar_scales({"train_epoch_time_s": [0.0, 0.0]}) == {}


def test_radius_is_inverted_and_clipped():
    assert radar_radius(5, 5, 100) == 1.0
    assert radar_radius(100, 5, 100) == pytest.approx(0.1)
    assert radar_radius(1, 5, 100) == 1.0
    assert radar_radius(500, 5, 100) == pytest.approx(0.1)
    assert radar_radius(20, 5, 100) > radar_radius(50, 5, 100)


def test_radar_plot_draws_the_learned_methods_on_the_stated_scales(tmp_path):
    methods = {
        "demo + MNN": _row(0.6, 0.7, 1.99),
        "demo + MCF": _row(0.55, 0.68, 2.03),
        "VLM+Bert CosSim": _row(0.6, 0.74, 0.15),  # zero-shot: not drawn
    }
    infos = {"demo": {"params_m": 1.4, "train_epoch_time_s": 314.0}}
    scales = radar_plot(methods, infos, tmp_path / "r.png")
    assert (tmp_path / "r.png").stat().st_size > 0
    assert set(scales) == {k for k, _, _ in RADAR_COSTS}
    assert scales["ms_per_pair"] == (1.0, 5.0)  # the baseline's 0.15 ms is not shown
    fixed = {"params_m": (5.0, 100.0), "ms_per_pair": (10.0, 150.0)}
    assert radar_plot(methods, infos, tmp_path / "f.png", scales=fixed) == fixed
    assert radar_plot({"x": _row(1, 1, 1)}, infos, tmp_path / "n.png") == {}
    assert not (tmp_path / "n.png").exists()


def test_overlap_plot_writes_a_figure(tmp_path):
    bins = {"m": [{"overlap": "0.0-0.1", "accuracy": 0.5, "f1": 0.4}]}
    overlap_plot(bins, tmp_path / "o.png")
    assert (tmp_path / "o.png").stat().st_size > 0
