"""The paper's plots of an evaluation: the radar of learned methods and the S2S
accuracy/F1 over overlap ratio."""

from __future__ import annotations

import math
from pathlib import Path
from typing import BinaryIO

import numpy as np

# the radar's cost axes: (key, label, unit) -- drawn inverted (inner = costlier)
RADAR_COSTS = (
    ("params_m", "Params", "M"),
    ("train_epoch_time_s", "Train time / epoch", "s"),
    ("ms_per_pair", "Inference / pair", "ms"),
)
_NICE = (1.0, 2.0, 5.0)  # axis bounds are 1-2-5 multiples of a power of ten


def _nice(x: float, up: bool) -> float:
    """The smallest 1-2-5 number >= x (up) or the largest <= x (down); x > 0."""
    e = math.floor(math.log10(x))
    cands = [m * 10.0**k for k in (e - 1, e, e + 1) for m in _NICE]
    return min(c for c in cands if c >= x) if up else max(c for c in cands if c <= x)


def radar_scales(values: dict[str, list[float]]) -> dict[str, tuple[float, float]]:
    """A stated range per cost axis that fits the runs shown: 1-2-5 bounds around
    the positive values, at least a factor of 4 wide (values within a factor of 4
    get [g / 2, 2 g] around their geometric mean g, rounded outwards), e.g. 1.99
    and 2.03 ms -> [1, 5] ms.
    Axes with no positive value get no range (drawn at the centre)."""
    out = {}
    for key, vals in values.items():
        pos = [v for v in vals if v > 0 and math.isfinite(v)]
        if not pos:
            continue
        lo, hi = min(pos), max(pos)
        if hi < 4 * lo:  # close values: a range that does not magnify noise
            lo, hi = math.sqrt(lo * hi) / 2, math.sqrt(lo * hi) * 2
        out[key] = (_nice(lo, up=False), _nice(hi, up=True))
    return out


def radar_radius(value: float, lo: float, hi: float) -> float:
    """Radius of a cost on an inverted axis [lo, hi]: 1 at lo, 0.1 at hi, clipped
    (a value outside the stated range sits on the rim or the inner ring)."""
    t = (value - lo) / (hi - lo)
    return float(1.0 - 0.9 * min(max(t, 0.0), 1.0))


def _model_of(method: str) -> str:
    """A method's model: its name without the allocator (``X + MCF`` -> ``X``)."""
    return method.removesuffix(" + MCF").removesuffix(" + MNN")


def line_styles(names: list[str]) -> dict[str, tuple[tuple, str]]:
    """A colour and a line style per method: one hue per model (its MNN and MCF
    rows share it) from tab10, or tab20 past ten models, MCF rows dashed."""
    from matplotlib import colormaps

    models = list(dict.fromkeys(map(_model_of, names)))
    colours = colormaps["tab10" if len(models) <= 10 else "tab20"].colors
    return {
        n: (
            colours[models.index(_model_of(n)) % len(colours)],
            "--" if n.endswith("+ MCF") else "-",
        )
        for n in names
    }


def radar_plot(
    methods: dict[str, dict],
    infos: dict[str, dict],
    path: Path,
    scales: dict[str, tuple[float, float]] | None = None,
) -> dict[str, tuple[float, float]]:
    """The paper's radar plot of the learned methods (the models in `infos`):
    accuracy and F1 on [0, 1], and parameters, training time per epoch and
    inference time per pair on inverted axes with stated ranges (`scales`, by
    ``RADAR_COSTS`` key; default :func:`radar_scales` of the runs shown, as the
    paper states its [5, 100] M, [5, 100] h and [10, 150] ms). The ranges are
    written into the axis labels and returned; nothing is drawn (and {} is
    returned) when no model is in `infos`.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = []
    for name, m in methods.items():
        model = name.rsplit(" + ", 1)[0]
        if model in infos:
            i = infos[model]
            costs = {
                "params_m": float(i["params_m"]),
                "train_epoch_time_s": float(i.get("train_epoch_time_s") or 0.0),
                "ms_per_pair": float(m["metrics"]["ms_per_pair"]),
            }
            rows.append((name, m["metrics"]["accuracy"], m["metrics"]["f1"], costs))
    if not rows:
        return {}
    if scales is None:
        scales = radar_scales({k: [r[3][k] for r in rows] for k, _, _ in RADAR_COSTS})
    labels = ["Accuracy [0, 1]", "F1 [0, 1]"]
    for key, label, unit in RADAR_COSTS:
        rng = scales.get(key)
        labels.append(
            f"{label}\n[{rng[0]:g}, {rng[1]:g}] {unit} (inv.)"
            if rng
            else f"{label}\n(not measured)"
        )
    ang = np.linspace(0, 2 * np.pi, len(labels), endpoint=False)
    fig = plt.figure(figsize=(5.5, 5.5))
    ax = fig.add_subplot(polar=True)
    styles = line_styles([r[0] for r in rows])
    for name, acc, f1, costs in rows:
        v = [acc, f1] + [
            radar_radius(costs[k], *scales[k]) if k in scales else 0.0
            for k, _, _ in RADAR_COSTS
        ]
        colour, style = styles[name]
        ax.plot(
            np.append(ang, ang[0]), np.append(v, v[0]), style, color=colour, label=name
        )
    ax.set_xticks(ang, labels, fontsize=7)
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120, format="png")
    plt.close(fig)
    return dict(scales)


def overlap_plot(bins: dict[str, list[dict]], path: Path) -> None:
    """Accuracy and F1 over the overlap-ratio bins of each method (the paper's S2S
    line plot), from :func:`sga.pipelines.matching_eval.overlap_bins`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    styles = line_styles(list(bins))
    for name, bs in bins.items():
        centres = [sum(map(float, b["overlap"].split("-"))) / 2 for b in bs]
        colour, style = styles[name]
        for ax, key in zip(axes, ("accuracy", "f1")):
            ax.plot(
                centres,
                [b[key] for b in bs],
                style,
                marker="o",
                markersize=3,
                color=colour,
                label=name,
            )
            ax.set_xlabel("overlap ratio")
            ax.set_ylabel(key)
    fig.legend(*axes[1].get_legend_handles_labels(), fontsize=7, loc="center right")
    fig.tight_layout(rect=(0, 0, 0.78, 1))  # the legend beside the plots
    fig.savefig(path, dpi=120, format="png")
    plt.close(fig)


def many_to_one_plot(
    recall: dict[str, dict[str, float]], path: Path | BinaryIO
) -> None:
    """Recall on the many-to-one frame nodes (several frame nodes observing one
    scan node) per method, one group of bars per test group
    (`{group: {method: recall}}`): the quantitative side of the paper's
    many-to-one illustration, the case MCF exists for."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = list(recall)
    methods = list(dict.fromkeys(m for g in groups for m in recall[g]))
    styles = line_styles(methods)
    fig, ax = plt.subplots(figsize=(12, 4.5))
    width = 0.8 / max(len(methods), 1)
    for i, name in enumerate(methods):
        colour, style = styles[name]
        xs = [k + (i - (len(methods) - 1) / 2) * width for k in range(len(groups))]
        ys = [recall[g].get(name, np.nan) for g in groups]
        ax.bar(
            xs,
            ys,
            width,
            color=colour,
            hatch="//" if style == "--" else None,
            edgecolor="white",
            label=name,
        )
    ax.set_xticks(range(len(groups)), groups)
    ax.set_ylim(0, 1)
    ax.set_ylabel("recall on many-to-one nodes")
    fig.legend(*ax.get_legend_handles_labels(), fontsize=7, loc="center right")
    fig.tight_layout(rect=(0, 0, 0.78, 1))
    fig.savefig(path, dpi=120, format="png")
    plt.close(fig)
