"""The paper's tables as Markdown: matching (per test group, many-to-one, frame size,
models), retrieval (Tables 6-7) and downstream registration."""

from __future__ import annotations

from typing import Any

import numpy as np

from sga.geometry.registration import GT_SOURCE
from sga.metrics.matching import EMPTY
from sga.metrics.registration import SUCCESS_THRESHOLDS


def rerank_label(name: str, row: dict[str, Any]) -> str:
    """The paper's Table 7 row name of a rerank result of method `name`."""
    if row["method"] == "baseline":
        return f"{name} + baseline"
    return f"{name} + Top {row['k']} + {row['method']} rerank"


def retrieval_tables_markdown(results: dict[str, dict[str, Any]]) -> str:
    """Paper-style Tables 6 (Recall@K of CLS) and 7 (rerank Recall@1 and time)."""
    lines = ["## Retrieval accuracy of the global scene descriptors (Table 6)", ""]
    ks = sorted({k for r in results.values() for k in r["recall"]})
    lines.append("| Method | " + " | ".join(f"Recall@{k}" for k in ks) + " |")
    lines.append("|---|" + "---|" * len(ks))
    for name, r in results.items():
        vals = " | ".join(f"{r['recall'][k]:.2f}" for k in ks)
        lines.append(f"| {name} | {vals} |")
    lines += [
        "",
        "## Correct scene graph retrieval and time per query (Table 7)",
        "",
        "| Method | Recall@1 | Time (s) |",
        "|---|---|---|",
    ]
    for name, r in results.items():
        best = max((row["recall@1"] for row in r["rerank"]), default=None)
        for row in r["rerank"]:
            label = rerank_label(name, row)
            val = f"{row['recall@1']:.2f}"
            if row["recall@1"] == best:
                val = f"**{val}**"
            lines.append(f"| {label} | {val} | {row['ms_per_query'] / 1e3:.3f} |")
    first = next(iter(results.values()), None)
    if first is not None:
        lines += [
            "",
            f"{first['queries']} queries, database of {first['database']} scan graphs.",
        ]
    return "\n".join(lines) + "\n"


GROUP_TITLES = {
    "self": "F2S Self Scan Group (Simple)",
    "cross": "F2S Cross Scan Group (Medium)",
    "open_vocab": "F2S Open-Vocabulary Group (Difficult)",
    "subscan": "Subscan-to-subscan (S2S)",
}


COLUMNS = (("accuracy", "Acc"), ("precision", "Pr"), ("recall", "Re"), ("f1", "F1"))


def matching_tables_markdown(results: dict[str, dict[str, dict]]) -> str:
    """The paper's tables: one per test group, best value per column in bold."""
    lines = []
    for group, methods in results.items():
        lines += [
            f"### {GROUP_TITLES.get(group, group)}",
            "",
            "| Method | Acc ↑ | Pr ↑ | Re ↑ | F1 ↑ | ms/pair ↓ |",
            "|---|---|---|---|---|---|",
        ]
        best = {k: max(m["metrics"][k] for m in methods.values()) for k, _ in COLUMNS}
        for name, m in methods.items():
            cells = []
            for k, _ in COLUMNS:
                v = m["metrics"][k]
                cells.append(f"**{v:.3f}**" if np.isclose(v, best[k]) else f"{v:.3f}")
            lines.append(
                f"| {name} | "
                + " | ".join(cells)
                + f" | {m['metrics']['ms_per_pair']:.2f} |"
            )
        lines.append("")
    return "\n".join(lines) + "\n"


def conventions_markdown(results: dict[str, dict[str, dict]], empty: str) -> str:
    """F1 per group and method under each convention for samples with nothing to
    find and nothing predicted (``f1_<convention>``, ``n_blank`` of
    :func:`sga.pipelines.matching_eval.evaluate_loader`); `empty` made the tables."""
    lines = [
        "### F1 by convention for samples with nothing to find",
        "",
        f"The tables above use `{empty}`; `empty samples`: nothing to find and"
        " nothing predicted.",
        "",
        "| Group | Method | "
        + " | ".join(f"F1 ({e})" for e in EMPTY)
        + " | empty samples |",
        "|---|---|" + "---|" * (len(EMPTY) + 1),
    ]
    for g, ms in results.items():
        for n, m in ms.items():
            v = m["metrics"]
            f1s = " | ".join(_fmt_or_dash(v.get(f"f1_{e}"), 3) for e in EMPTY)
            lines.append(f"| {g} | {n} | {f1s} | {int(v.get('n_blank', 0))} |")
    return "\n".join(lines) + "\n\n"


def overlap_markdown(by_overlap: dict[str, dict[str, list[dict]]]) -> str:
    """S2S F1 per overlap-ratio bin under each convention
    (`{convention: {method: overlap_bins(...)}}`), the paper's line plot as a table."""
    lines = []
    for empty, methods in by_overlap.items():
        first = next(iter(methods.values()), None)
        if not first:
            continue
        lines += [
            f"### S2S F1 by overlap ratio (empty samples: {empty})",
            "",
            "| Method | "
            + " | ".join(
                f"{b['overlap']} ({b['samples']}, {b['blank']} empty)" for b in first
            )
            + " |",
            "|---|" + "---|" * len(first),
        ]
        for name, bs in methods.items():
            lines.append(
                f"| {name} | " + " | ".join(_fmt_or_dash(b["f1"], 3) for b in bs) + " |"
            )
        lines.append("")
    return "\n".join(lines) + "\n" if lines else ""


def m2o_markdown(results: dict[str, dict[str, dict]]) -> str:
    """Recall on the many-to-one subset (frame nodes sharing a scan node)."""
    rows = [
        (g, n, m["metrics"])
        for g, ms in results.items()
        for n, m in ms.items()
        if m["metrics"].get("m2o_n_samples", 0) > 0
    ]
    if not rows:
        return ""
    lines = [
        "### Many-to-one subset",
        "",
        "| Group | Method | M2O recall ↑ | M2O F1 ↑ | samples |",
        "|---|---|---|---|---|",
    ]
    lines += [
        f"| {g} | {n} | {m['m2o_recall']:.3f} | {m['m2o_f1']:.3f} | "
        f"{int(m['m2o_n_samples'])} |"
        for g, n, m in rows
    ]
    return "\n".join(lines) + "\n\n"


def size_markdown(by_size: dict[str, dict[str, list[dict]]]) -> str:
    """F1 per graph-0 size bin (`{group: {method: size_bins(...)}}`, F2S groups):
    where small frames are lost or won."""
    lines = []
    for group, bins in by_size.items():
        if not bins:
            continue
        first = next(iter(bins.values()))
        lines += [
            f"### F1 by frame size: {GROUP_TITLES.get(group, group)}",
            "",
            "| Method | "
            + " | ".join(f"{b['nodes']} nodes ({b['samples']})" for b in first)
            + " |",
            "|---|" + "---|" * len(first),
        ]
        for name, bs in bins.items():
            lines.append(
                f"| {name} | " + " | ".join(f"{b['f1']:.3f}" for b in bs) + " |"
            )
        lines.append("")
    return "\n".join(lines) + "\n" if lines else ""


def models_markdown(infos: dict[str, dict]) -> str:
    """Parameter count and training time per epoch of each checkpoint."""
    if not infos:
        return ""
    lines = [
        "### Models",
        "",
        "| Model | Params (M) | Train time / epoch (s) | Pairs / epoch |",
        "|---|---|---|---|",
    ]
    for name, i in infos.items():
        t = i.get("train_epoch_time_s")
        lines.append(
            f"| {name} | {i['params_m']:.2f} | "
            f"{'-' if t is None else f'{t:.0f}'} | "
            f"{i.get('train_pairs_per_epoch') or '-'} |"
        )
    return "\n".join(lines) + "\n"


REGISTRATION_GROUP_TITLES = {
    "self": "F2S self scan (frame -> its scan)",
    "cross": "F2S cross scan (frame -> the other scan)",
    "subscan": "S2S (scan -> scan)",
}


def _fmt_or_dash(x: float | None, digits: int) -> str:
    return "–" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def registration_markdown(summary: dict) -> str:
    """The paper's registration tables, one per group; best non-GT row in bold.

    `summary` is :func:`sga.pipelines.registration_eval.summarize`'s.

    Ground-truth rows (an upper bound) and rows whose every run failed are left
    out of the bolding (ground truth in italics); a success rate of 0 is never
    bold.
    """
    cols: list[tuple[str, str, int, bool]] = []  # key, header, digits, higher better
    for t, r in SUCCESS_THRESHOLDS:
        k = f"{t:g}m_{r:g}deg"
        cols += [
            (f"sr@{k}", f"SR↑ ≤{t:g}m,{r:g}°", 3, True),
            (f"rre@{k}", "RRE↓ (°)", 2, False),
            (f"rte@{k}", "RTE↓ (m)", 3, False),
        ]
    cols.append(("time_s", "Time↓ (s)", 2, False))
    lines: list[str] = []
    for g, s in summary.items():
        lines += [f"## {REGISTRATION_GROUP_TITLES.get(g, g)}: {s['n_pairs']} pairs", ""]
        head = ["Correspondence method"] + [c[1] for c in cols] + ["failed", "n"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        rows = s["rows"]
        rank = [  # rows that never ran (all failed) win nothing, not even time
            k
            for k, v in rows.items()
            if v["source"] != GT_SOURCE and v["failed"] < v["n"]
        ]
        best = {}
        for key, _, _, hi in cols:
            vals = [rows[k][key] for k in rank if np.isfinite(rows[k].get(key, np.nan))]
            if vals and (not hi or max(vals) > 0):  # no bold for a zero rate
                best[key] = max(vals) if hi else min(vals)
        for label, v in rows.items():
            gt = v["source"] == GT_SOURCE
            cells = [f"*{label} (upper bound)*" if gt else label]
            for key, _, d, _ in cols:
                c = _fmt_or_dash(v.get(key), d)
                if not gt and key in best and c == _fmt_or_dash(best[key], d):
                    c = f"**{c}**"
                cells.append(c)
            cells += [str(v["failed"]), str(v["n"])]
            lines.append("| " + " | ".join(cells) + " |")
        lines += ["", "| Correspondences | precision | recall | pairs/sample |"]
        lines.append("|---|---|---|---|")
        for src, q in s["matching"].items():
            lines.append(
                f"| {'GT pairs' if src == GT_SOURCE else src} | "
                f"{q['precision']:.3f} | {q['recall']:.3f} | {q['predicted']:.1f} |"
            )
        lines.append("")
    return "\n".join(lines)
