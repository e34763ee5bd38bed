"""The paper's plots of an evaluation: the radar of learned methods and the S2S
accuracy/F1 over overlap ratio."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def radar_plot(methods: dict[str, dict], infos: dict[str, dict], path: Path) -> None:
    """The paper's radar plot: accuracy, F1, parameters, training and inference time.

    Costs are drawn inverted and min-max scaled over the plotted models (larger =
    better on every axis).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = []
    for name, m in methods.items():
        model = name.rsplit(" + ", 1)[0]
        if model in infos:
            i = infos[model]
            rows.append(
                (
                    name,
                    m["metrics"]["accuracy"],
                    m["metrics"]["f1"],
                    i["params_m"],
                    i.get("train_epoch_time_s") or 0.0,
                    m["metrics"]["ms_per_pair"],
                )
            )
    if not rows:
        return
    arr = np.asarray([r[1:] for r in rows], dtype=float)
    for c in (2, 3, 4):  # costs: invert and scale to [0.1, 1]
        lo, hi = arr[:, c].min(), arr[:, c].max()
        arr[:, c] = 1.0 if hi == lo else 1 - 0.9 * (arr[:, c] - lo) / (hi - lo)
    labels = [
        "Accuracy",
        "F1",
        "Params (inv.)",
        "Train time (inv.)",
        "Inference (inv.)",
    ]
    ang = np.linspace(0, 2 * np.pi, len(labels), endpoint=False)
    fig = plt.figure(figsize=(5, 5))
    ax = fig.add_subplot(polar=True)
    for r, v in zip(rows, arr):
        ax.plot(np.append(ang, ang[0]), np.append(v, v[0]), label=r[0])
    ax.set_xticks(ang, labels, fontsize=8)
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def overlap_plot(bins: dict[str, list[dict]], path: Path) -> None:
    """Accuracy and F1 over the overlap-ratio bins of each method (the paper's S2S
    line plot), from :func:`sga.pipelines.evaluation.overlap_bins`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for name, bs in bins.items():
        centres = [sum(map(float, b["overlap"].split("-"))) / 2 for b in bs]
        for ax, key in zip(axes, ("accuracy", "f1")):
            ax.plot(centres, [b[key] for b in bs], marker="o", label=name)
            ax.set_xlabel("overlap ratio")
            ax.set_ylabel(key)
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
