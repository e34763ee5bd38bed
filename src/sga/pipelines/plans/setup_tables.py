"""Tables 1 (dataset statistics) and 2 (the ablation variants) as plans: the
statistics of the scale's synthetic set by ``python -m sga.data.stats`` beside
the paper's, and each variant's encoder, matcher and allocator as its configs
name them.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import yaml

from sga.data.safe_files import read_text
from sga.pipelines.jobs import OUT, Job, Outcome
from sga.pipelines.plans.common import Scale, read_job_results
from sga.pipelines.plans.matching import MODEL_ROWS

STATS_MAX_BYTES = 4 << 20  # the statistics page (a few kB)
CONFIG_MAX_BYTES = 1 << 20  # a config file
MATCHERS = {"CosineMatcher": "Eff. Matcher (L)", "LightGlue3D": "LightGlue3D (H)"}


def stats_jobs(scale: Scale, seeds: int) -> list[Job]:
    """One ``sga.data.stats`` of the scale's synthetic set (generated if missing)."""
    argv = (*scale.eval_args, "--out", OUT)
    cpu = replace(scale.eval_resources, gpus=0)  # no model runs
    return [Job("dataset_stats", "sga.data.stats", argv, "run", cpu)]


def render_stats(
    outcomes: dict[str, Outcome], scale: Scale, seeds: int
) -> dict[str, tuple[str, dict]]:
    """Table 1: the statistics page, its sections one level down."""
    outcome = outcomes["dataset_stats"]
    stats = read_job_results(outcome, "stats.json")
    root = Path(str(stats.get("root", "")))
    if root.is_absolute() and root.is_relative_to(Path.cwd()):
        stats["root"] = str(root.relative_to(Path.cwd()))  # no machine's path
    text = read_text(Path(outcome.result or "") / "stats.md", STATS_MAX_BYTES)
    body = text.partition("\n")[2].replace("\n## ", "\n#### ")  # under this title
    title = "Table 1: dataset statistics"
    md = (
        f"### {title}\n\n`python -m sga.experiments run 01 --scale {scale.name}`: "
        f"`python -m sga.data.stats` of the {scale.name} scale's synthetic set "
        f"(`{stats['root']}`), the paper's numbers beside.\n{body}"
    )
    return {"01": (md, {"title": title, "stats": stats})}


def _components(folder: Path, configs: tuple[str, ...]) -> dict[str, str]:
    """The class names of the model's parts (``encoder``, ``matcher``) in the
    stacked configs, each file read once (a later file's part wins)."""
    names = {"encoder": "—", "matcher": "—"}
    for c in configs:
        doc = yaml.safe_load(read_text(folder / c, CONFIG_MAX_BYTES, what="config"))
        parts = ((doc or {}).get("model") or {}).get("init_args", {})
        for part in names:
            spec = parts.get(part)
            if isinstance(spec, dict) and "class_path" in spec:
                names[part] = spec["class_path"].rsplit(".", 1)[-1]
    return names


def variant_jobs(scale: Scale, seeds: int) -> list[Job]:
    """Table 2 runs nothing: it is read from the configs."""
    return []


def render_variants(
    outcomes: dict[str, Outcome], scale: Scale, seeds: int
) -> dict[str, tuple[str, dict]]:
    """Table 2: every variant the scale trains, from its configs (no jobs)."""
    rows = []
    for model, (label, allocs) in MODEL_ROWS.items():
        configs = scale.models[model]
        parts = _components(Path(scale.configs), configs)
        for alloc in allocs:
            rows.append(
                {
                    "method": label if model == "sgreg" else f"{label} + {alloc}",
                    "encoder": parts["encoder"],
                    "matcher": MATCHERS.get(parts["matcher"], parts["matcher"]),
                    "allocator": alloc,
                    "configs": list(configs),
                }
            )
    title = "Table 2: ablation variants"
    md = [
        f"### {title}\n\n`python -m sga.experiments run 02 --scale {scale.name}`: "
        "the variants of Tables 3-5 and 8 as their configs build them "
        "(one fit gives a model's MNN and MCF rows).\n\n",
        "| Method | Encoder | Matcher | Allocator | Configs |\n|---|---|---|---|---|\n",
    ]
    for r in rows:
        configs = ", ".join(f"`{c}`" for c in r["configs"])
        md.append(
            f"| {r['method']} | {r['encoder']} | {r['matcher']} | {r['allocator']} "
            f"| {configs} |\n"
        )
    return {"02": ("".join(md), {"title": title, "rows": rows})}
