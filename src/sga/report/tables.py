"""The paper's tables as Markdown."""

from __future__ import annotations

from typing import Any


def retrieval_tables_markdown(results: dict[str, dict[str, Any]]) -> str:
    """Paper-style Tables 7 (Recall@K of CLS) and 8 (rerank Recall@1 and time)."""
    lines = ["## Retrieval accuracy of the global scene descriptors (Table 7)", ""]
    ks = sorted({k for r in results.values() for k in r["recall"]})
    lines.append("| Method | " + " | ".join(f"Recall@{k}" for k in ks) + " |")
    lines.append("|---|" + "---|" * len(ks))
    for name, r in results.items():
        vals = " | ".join(f"{r['recall'][k]:.2f}" for k in ks)
        lines.append(f"| {name} | {vals} |")
    lines += [
        "",
        "## Correct scene graph retrieval and time per query (Table 8)",
        "",
        "| Method | Recall@1 | Time (s) |",
        "|---|---|---|",
    ]
    for name, r in results.items():
        best = max((row["recall@1"] for row in r["rerank"]), default=None)
        for row in r["rerank"]:
            label = (
                f"{name} + baseline"
                if row["method"] == "baseline"
                else f"{name} + Top {row['k']} + {row['method']} rerank"
            )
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
