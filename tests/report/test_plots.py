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


@pytest.fixture
def saved(monkeypatch) -> list:
    """The figures the plot functions save, kept for inspection (a PNG's bytes
    say little about what was drawn)."""
    from matplotlib.figure import Figure

    figures, real = [], Figure.savefig

    def keep(self, *a, **k):  # noqa: ANN001, ANN202
        figures.append(self)
        return real(self, *a, **k)

    monkeypatch.setattr(Figure, "savefig", keep)
    return figures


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


def test_radar_plot_draws_the_learned_methods_on_the_stated_scales(tmp_path, saved):
    methods = {
        "demo + MNN": _row(0.6, 0.7, 1.99),
        "demo + MCF": _row(0.55, 0.68, 2.03),
        "VLM+Bert CosSim": _row(0.6, 0.74, 0.15),  # zero-shot: not drawn
    }
    infos = {"demo": {"params_m": 1.4, "train_epoch_time_s": 314.0}}
    scales = radar_plot(methods, infos, tmp_path / "r.png")
    assert set(scales) == {k for k, _, _ in RADAR_COSTS}
    assert scales["ms_per_pair"] == (1.0, 5.0)  # the baseline's 0.15 ms is not shown
    (fig,) = saved
    (ax,) = fig.axes
    lines = {ln.get_label(): ln.get_ydata() for ln in ax.get_lines()}
    assert set(lines) == {"demo + MNN", "demo + MCF"}  # no zero-shot baseline
    keys = [k for k, _, _ in RADAR_COSTS]
    for name, (acc, f1, ms) in {"demo + MNN": (0.6, 0.7, 1.99),
                                "demo + MCF": (0.55, 0.68, 2.03)}.items():  # fmt: skip
        r = lines[name]
        assert r[0] == r[-1]  # a closed polygon
        assert (r[0], r[1]) == pytest.approx((acc, f1))
        i = 2 + keys.index("ms_per_pair")
        assert r[i] == pytest.approx(radar_radius(ms, *scales["ms_per_pair"]))
    tick_labels = [t.get_text() for t in ax.get_xticklabels()]
    assert any("[1, 5]" in s for s in tick_labels)  # the stated scale, on the axis
    fixed = {"params_m": (5.0, 100.0), "ms_per_pair": (10.0, 150.0)}
    assert radar_plot(methods, infos, tmp_path / "f.png", scales=fixed) == fixed
    assert radar_plot({"x": _row(1, 1, 1)}, infos, tmp_path / "n.png") == {}
    assert not (tmp_path / "n.png").exists()


def test_overlap_plot_draws_accuracy_and_f1_over_the_bin_centres(tmp_path, saved):
    bins = {
        "m": [
            {"overlap": "0.0-0.1", "accuracy": 0.5, "f1": 0.4},
            {"overlap": "0.4-0.6", "accuracy": 0.9, "f1": 0.8},
        ]
    }
    overlap_plot(bins, tmp_path / "o.png")
    assert (tmp_path / "o.png").is_file()
    (fig,) = saved
    acc_ax, f1_ax = fig.axes
    for ax, key, want in ((acc_ax, "accuracy", (0.5, 0.9)), (f1_ax, "f1", (0.4, 0.8))):
        (line,) = ax.get_lines()
        assert ax.get_ylabel() == key and line.get_label() == "m"
        assert list(line.get_xdata()) == pytest.approx([0.05, 0.5])
        assert list(line.get_ydata()) == pytest.approx(list(want))


def test_a_models_two_allocator_rows_share_a_hue_and_mcf_is_dashed():
    from sga.report.plots import line_styles

    names = ["VLM CosSim", "A + MNN", "A + MCF", *(f"M{i} + MNN" for i in range(9))]
    st = line_styles(names)
    assert st["A + MNN"][0] == st["A + MCF"][0] != st["VLM CosSim"][0]
    assert st["A + MCF"][1] == "--" and st["A + MNN"][1] == "-"
    assert len({c for c, _ in st.values()}) == 11  # 11 models past tab10: tab20
