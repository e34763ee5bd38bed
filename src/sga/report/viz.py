"""Plots (matplotlib): scene graphs in 3D, matches, dataset statistics, results.

M/N: nodes of graph 0/1. Used by ``python -m sga.align --png`` and the notebooks.
No backend is chosen here; command-line callers select Agg before plotting.

Match colours follow the paper's figures: correct green, incorrect red, missed
(a ground-truth pair the prediction does not contain) grey dashed; without
ground truth every predicted match is blue.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sga.data.durable import atomic_write
from sga.data.scene_graph import SceneGraph
from sga.geometry.rigid import apply
from sga.report.tables import matching_tables_markdown

COLOURS = {
    "correct": "tab:green",
    "incorrect": "tab:red",
    "missed": "0.55",
    "predicted": "tab:blue",
}


def _np(x: Any) -> np.ndarray:
    return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)


def match_outcomes(matches0: Any, gt0: Any | None = None) -> dict[str, np.ndarray]:
    """Pairs `[K, 2]` (i, j) per outcome.

    Without ground truth: ``{"predicted": ...}``. With `gt0` `[M]`:
    ``correct`` (pred = gt >= 0), ``incorrect`` (pred >= 0, pred != gt, drawn to
    the predicted node) and ``missed`` (gt >= 0, pred != gt, drawn to the
    ground-truth node).
    """
    p = _np(matches0).astype(np.int64).reshape(-1)
    i = np.arange(len(p))

    def pairs(sel: np.ndarray, j: np.ndarray) -> np.ndarray:
        return np.stack([i[sel], j[sel]], axis=1).reshape(-1, 2)

    if gt0 is None:
        return {"predicted": pairs(p >= 0, p)}
    g = _np(gt0).astype(np.int64).reshape(-1)
    return {
        "correct": pairs((p >= 0) & (p == g), p),
        "incorrect": pairs((p >= 0) & (p != g), p),
        "missed": pairs((g >= 0) & (p != g), g),
    }


def _axes3d(ax: Any | None, figsize: tuple[float, float] = (7, 6)) -> tuple[Any, Any]:
    if ax is not None:
        return ax.figure, ax
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=figsize)
    return fig, fig.add_subplot(projection="3d")


def _moved(graph: SceneGraph, T: Any | None, offset: Sequence[float] | None):
    p = graph.pos.double().numpy()
    if T is not None:
        T = _np(T).astype(np.float64)
        p = apply(T, p)
    if offset is not None:
        p = p + np.asarray(offset, dtype=np.float64)
    return p


def plot_scene_graph(
    graph: SceneGraph,
    ax: Any | None = None,
    color: str = "tab:blue",
    transform: Any | None = None,
    offset: Sequence[float] | None = None,
    edges: bool = True,
    labels: bool = False,
    label: str | None = None,
    size: float = 25.0,
) -> Any:
    """Draw a scene graph in 3D: nodes at their centres, edges as thin lines.

    Args:
        graph: the graph (its `edge_index` when set, else no edges).
        ax: a 3D axes; None = a new figure.
        color: node colour.
        transform: 4x4 applied to the positions first (e.g. B<-A).
        offset: shift `[3]` added after the transform (to separate two graphs).
        edges: draw the edges.
        labels: write the label names beside the nodes.
        label: legend entry.
        size: marker size.

    Returns:
        The axes.
    """
    _, ax = _axes3d(ax)
    p = _moved(graph, transform, offset)
    if edges and graph.edge_index is not None and graph.edge_index.numel():
        for j, i in graph.edge_index.t().tolist():
            ax.plot(*p[[j, i]].T, color=color, lw=0.4, alpha=0.35)
    ax.scatter(*p.T, s=size, color=color, depthshade=False, label=label)
    if labels:
        for (x, y, z), name in zip(p, graph.names):
            ax.text(x, y, z, name, fontsize=6)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    return ax


def plot_matches(
    graph0: SceneGraph,
    graph1: SceneGraph,
    matches0: Any,
    gt0: Any | None = None,
    transform0: Any | None = None,
    offset: Sequence[float] | None = None,
    ax: Any | None = None,
    title: str | None = None,
    labels: bool = False,
) -> Any:
    """Both graphs and their correspondences, coloured by outcome.

    Args:
        graph0: graph A (query).
        graph1: graph B (map).
        matches0: `[M]` predicted index into graph B, -1 = none.
        gt0: `[M]` ground truth, or None.
        transform0: 4x4 that moves graph A into B's frame (the estimate).
        offset: shift `[3]` of graph A after the transform; None = lift A above
            B by 1.5x B's height range + 1 m, so the lines stay visible.
        ax: a 3D axes; None = a new figure.
        title: axes title.
        labels: write label names.

    Returns:
        The figure.
    """
    fig, ax = _axes3d(ax)
    if offset is None:
        z = graph1.pos[:, 2].double().numpy() if graph1.num_nodes else np.zeros(1)
        offset = (0.0, 0.0, 1.5 * float(np.ptp(z)) + 1.0)
    p0 = _moved(graph0, transform0, offset)
    p1 = _moved(graph1, None, None)
    plot_scene_graph(graph1, ax, "tab:orange", label="B", labels=labels)
    plot_scene_graph(
        graph0, ax, "tab:purple", transform0, offset, label="A", labels=labels
    )
    outcomes = match_outcomes(matches0, gt0)
    counts = []
    for kind, pairs in outcomes.items():
        style = "--" if kind == "missed" else "-"
        for n, (i, j) in enumerate(pairs):
            ax.plot(
                *np.stack([p0[i], p1[j]]).T,
                style,
                color=COLOURS[kind],
                lw=1.2,
                label=kind if n == 0 else None,
            )
        counts.append(f"{kind} {len(pairs)}")
    ax.legend(loc="upper left", fontsize=7)
    ax.set_title((title + "\n" if title else "") + ", ".join(counts), fontsize=9)
    return fig


def save_figure(fig: Any, path: str | os.PathLike, dpi: int = 120) -> None:
    """Save a figure as PNG (atomically) and close it."""
    import matplotlib.pyplot as plt

    with atomic_write(path, "wb") as f:
        fig.savefig(f, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)


# ---------------------------------------------------------------------------
# dataset statistics and results


def plot_dataset_statistics(stats: Mapping[str, Any]) -> Any:
    """Node counts, many-to-one ratio and S2S overlap histogram per group.

    Args:
        stats: output of :func:`sga.data.stats.dataset_stats`.

    Returns:
        The figure (three panels).
    """
    import matplotlib.pyplot as plt

    groups = stats["groups"]
    keys = sorted(groups)
    names = ["/".join(k) if isinstance(k, tuple) else str(k) for k in keys]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    x = np.arange(len(keys))
    for side, dx, lab in (("n0", -0.2, "graph 0"), ("n1", 0.2, "graph 1")):
        mean = [groups[k][side][0] if groups[k][side] else 0.0 for k in keys]
        lo = [
            groups[k][side][0] - groups[k][side][1] if groups[k][side] else 0
            for k in keys
        ]
        hi = [
            groups[k][side][2] - groups[k][side][0] if groups[k][side] else 0
            for k in keys
        ]
        axes[0].bar(x + dx, mean, 0.4, yerr=[lo, hi], capsize=3, label=lab)
    axes[0].set_title("nodes per graph (mean, min-max)")
    axes[1].bar(x, [groups[k]["m2o"] for k in keys], color="tab:gray")
    axes[1].set_title("many-to-one ratio [%]")
    for ax in axes[:2]:
        ax.set_xticks(x, names, rotation=45, ha="right", fontsize=7)
    axes[0].legend(fontsize=7)
    hists = [
        (n, groups[k]["overlap_hist"])
        for n, k in zip(names, keys)
        if "overlap_hist" in groups[k]
    ]
    centres = np.linspace(0.05, 0.95, 10)
    for n, h in hists:
        axes[2].plot(centres, h, marker="o", label=n)
    axes[2].set_title("S2S overlap ratio histogram")
    axes[2].set_xlabel("overlap ratio")
    if hists:
        axes[2].legend(fontsize=7)
    fig.tight_layout()
    return fig


def load_results(path: str | os.PathLike) -> dict[str, dict[str, dict[str, float]]]:
    """The `results` section {group: {method: metrics}} of an evaluation JSON."""
    doc = json.loads(Path(path).read_text())
    return doc["results"]


def results_markdown(results: Mapping[str, Mapping[str, Mapping[str, float]]]) -> str:
    """The paper's tables (:func:`sga.report.tables.matching_tables_markdown`) of
    {group: {method: m}}."""
    return matching_tables_markdown(
        {g: {n: {"metrics": m} for n, m in ms.items()} for g, ms in results.items()}
    )


def plot_results(
    results: Mapping[str, Mapping[str, Mapping[str, float]]],
    metrics: Sequence[str] = ("precision", "recall", "f1"),
) -> Any:
    """Grouped bars of `metrics` per method, one panel per test group."""
    import matplotlib.pyplot as plt

    groups = list(results)
    fig, axes = plt.subplots(
        1, max(len(groups), 1), figsize=(4.5 * max(len(groups), 1), 4), squeeze=False
    )
    for ax, g in zip(axes[0], groups):
        methods = list(results[g])
        x = np.arange(len(methods))
        w = 0.8 / len(metrics)
        for k, m in enumerate(metrics):
            ax.bar(
                x + (k - (len(metrics) - 1) / 2) * w,
                [results[g][n][m] for n in methods],
                w,
                label=m,
            )
        ax.set_xticks(x, methods, rotation=30, ha="right", fontsize=7)
        ax.set_ylim(0, 1)
        ax.set_title(g)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def save_alignment_figure(
    path: str | os.PathLike,
    graph0: SceneGraph,
    graph1: SceneGraph,
    result: Any,
    gt0: Any | None = None,
) -> None:
    """Draw an :class:`~sga.pipelines.align_graphs.Alignment` (A moved by its transform)
    into a PNG at `path`."""
    import matplotlib

    matplotlib.use("Agg")
    fig = plot_matches(
        graph0,
        graph1,
        result.matches0,
        gt0,
        transform0=result.transformation,
        title=f"{graph0.num_nodes} -> {graph1.num_nodes} nodes, "
        f"{int((result.matches0 >= 0).sum())} matches, "
        f"{result.num_inliers} consistent",
    )
    save_figure(fig, path)
