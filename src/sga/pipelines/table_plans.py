"""The paper's tables as experiment plans: fits and evaluations as jobs, rendered.

A table (:data:`TABLES`) names the jobs that produce it at a scale
(:data:`SCALES`: ``demo``, the `make demo` recipe's size on two CPU cores, or
``paper``, the full-size models on the paper-size synthetic set) and renders
their results beside the paper's numbers (:mod:`sga.report.paper_numbers`) into
``<out>/<scale>/table_NN.md`` and ``.json``. Jobs run through
:func:`sga.pipelines.jobs.launch`, so a fit shared by two tables runs once and a
rerun does only what is missing. Tables without a plan yet are listed with the
command that produces their numbers today (:data:`NOT_PLANNED`); they are
reported as such by every run, never skipped silently.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from sga.data.durable import atomic_write
from sga.data.errors import DataError
from sga.data.safe_files import JSON_MAX_BYTES, read_bytes, read_text
from sga.metrics.intervals import format_interval
from sga.pipelines.jobs import OUT, REF, Job, Outcome, Resources
from sga.report import paper_numbers as paper

GROUPS = {"self": "03", "cross": "04", "open_vocab": "05"}  # group -> table
GROUP_TITLES = {
    "self": "Matching, self-scan group (simple)",
    "cross": "Matching, cross-scan group (medium)",
    "open_vocab": "Matching, open-vocabulary test set (difficult)",
}
# measured counts of F2S training pairs (python -m sga.data.stats on the default
# set; bench/bench_synth_paper.py on the paper preset)
TRAIN_PAIRS = {"demo": 16_584, "paper": 555_162}
TRAINING_BENCH = Path("bench/results/training.json")  # bench/bench_training.py
FIGURE_MAX_BYTES = 32 << 20  # a PNG an evaluation drew


@dataclass(frozen=True)
class Scale:
    """How big the experiments are: the config of each model, extra arguments of
    every fit and evaluation, the epochs, and what a job asks of a machine."""

    name: str
    models: dict[str, tuple[str, ...]]  # model -> its --config files, in order
    fit_args: tuple[str, ...]
    eval_args: tuple[str, ...]
    epochs: int
    fit_resources: Resources
    eval_resources: Resources
    seeds: int  # seeds of the tables that are not headline results


SCALES = {
    "demo": Scale(
        "demo",
        {
            "h_dgsa": ("demo.yaml",),
            "l_dgsa": ("demo_l.yaml",),
            "h_ffn": ("demo.yaml", "demo_variants/h_ffn.yaml"),
            "h_tgnn": ("demo.yaml", "demo_variants/h_tgnn.yaml"),
            "l_tgnn": ("demo_l.yaml", "demo_variants/l_tgnn.yaml"),
            "sgreg": ("demo_sgreg.yaml",),
        },
        (),
        (),
        3,
        Resources(cpus=2, gpus=0, mem_gb=6, timeout_min=60),
        Resources(cpus=2, gpus=0, mem_gb=6, timeout_min=30),
        1,
    ),
    "paper": Scale(
        "paper",
        {
            "h_dgsa": ("f2s/h_dgsa_mcf.yaml",),
            "l_dgsa": ("f2s/l_dgsa_mcf.yaml",),
            "h_ffn": ("f2s/h_ffn_mnn.yaml",),
            "h_tgnn": ("f2s/h_tgnn_mnn.yaml",),
            "l_tgnn": ("f2s/l_tgnn_mnn.yaml",),
            "sgreg": ("f2s/sgreg.yaml",),
        },
        ("--data.synth_preset=paper",),
        ("--synth-preset", "paper"),
        30,
        Resources(cpus=8, gpus=1, mem_gb=64, timeout_min=48 * 60),
        Resources(cpus=8, gpus=1, mem_gb=32, timeout_min=4 * 60),
        3,
    ),
}

# model -> (the paper's row name, the allocators whose rows it gives)
MODEL_ROWS = {
    "l_tgnn": ("Ours L T-GNN", ("MNN",)),
    "l_dgsa": ("Ours L DGSA", ("MNN", "MCF")),
    "h_ffn": ("Ours H FFN", ("MNN",)),
    "h_tgnn": ("Ours H T-GNN", ("MNN",)),
    "h_dgsa": ("Ours H DGSA", ("MNN", "MCF")),
    "sgreg": ("SG-Reg", ("MNN",)),
}
FEATURE_SETS = {  # Table 10: overlay -> the paper's feature label
    "vl": "f_vl",
    "vl_t": "f_vl + f_t",
    "vl_g": "f_vl + f_g",
    "vl_t_g": "f_vl + f_t + f_g",
}

NOT_PLANNED = {
    "01": "dataset statistics: python -m sga.data.stats DIR",
    "02": "the ablation variants (a list of configs, no results): configs/f2s/",
    "06": "retrieval@K: python -m sga.evaluate_retrieval --align-ckpt A "
    "--retrieval-ckpt R",
    "07": "retrieval with reranking: python -m sga.evaluate_retrieval (cross-scan set)",
    "08": "S2S matching: python -m sga.fit fit --config s2s/<model>.yaml, then "
    "python -m sga.evaluate --task s2s",
    "09": "registration, cross-scan: python -m sga.evaluate_registration",
    "11": "S2S with the F2S model fine-tuned: configs/f2s_to_s2s_finetune.yaml "
    "(H only)",
    "12": "joint training on all data: configs/joint_all.yaml (H only)",
    "13": "F2S registration at several thresholds: python -m sga.evaluate_registration"
    " (GeoTransformer cannot be installed here)",
    "14": "S2S registration at several thresholds: bench/bench_s2s_registration.py",
    "radar_s2s": "the S2S radar: python -m sga.evaluate --task s2s (radar.png) of "
    "the S2S fits (Table 8, not planned yet)",
    "overlap": "S2S accuracy / F1 over overlap: python -m sga.evaluate --task s2s "
    "(s2s_overlap.png)",
}


# ---------------------------------------------------------------------------
# jobs


def fit_job(
    name: str,
    configs: Sequence[str],
    seed: int,
    scale: Scale,
    overrides: Sequence[str] = (),
) -> Job:
    """One fit of `configs` (stacked) with `seed` into its job folder."""
    argv = ["fit"]
    for c in configs:
        argv += ["--config", c]
    argv += [
        f"--seed_everything={seed}",
        "--trainer.logger=false",
        "--trainer.enable_progress_bar=false",
        "--trainer.default_root_dir",
        OUT,
        *scale.fit_args,
        *overrides,
    ]
    hours, basis = fit_estimate(name, scale)
    return Job(name, "sga.fit", tuple(argv), "fit", scale.fit_resources, hours, basis)


def eval_job(
    name: str,
    fit: str | None,
    scale: Scale,
    baselines: bool = False,
    protocol: str = "paper",
    extra: Sequence[str] = (),
) -> Job:
    """`python -m sga.evaluate` of job `fit`'s checkpoint (None: the baselines
    alone; with `baselines` false, without them)."""
    argv = ["--out", OUT, "--protocol", protocol, *scale.eval_args, *extra]
    if fit is not None:
        argv += ["--ckpt", REF + fit]
    if not baselines:
        argv.append("--baselines")  # an empty list: the checkpoint's rows only
    return Job(name, "sga.evaluate", tuple(argv), "run", scale.eval_resources)


@functools.cache
def training_rate(model: str, threads: int) -> float | str:
    """This tree's training pairs/s of `model` on `threads` CPU threads, as
    ``bench/bench_training.py`` last measured it (read once), or why there is none."""
    try:
        doc = json.loads(read_text(TRAINING_BENCH, JSON_MAX_BYTES, what="bench result"))
        rows = doc["rows"]
    except (DataError, KeyError, TypeError, json.JSONDecodeError):
        return f"no {TRAINING_BENCH} to go by"
    rates = [
        r["pairs/s"]
        for r in rows
        if r.get("model") == model
        and r.get("threads") == threads
        and "this tree" in str(r.get("code"))
    ]
    return (
        rates[-1]
        if rates
        else f"{TRAINING_BENCH} has no {model} row at {threads} threads"
    )


def fit_estimate(name: str, scale: Scale) -> tuple[float | None, str]:
    """Hours of fit `name` from the training bench's measured pairs/s (CPU) of
    the scale's H DGSA model (the rate of the other models is not measured: it
    is taken from that one), or (None, why) without a measurement."""
    model = "demo" if scale.name == "demo" else "H"
    threads = min(2, scale.fit_resources.cpus)
    rate = training_rate(model, threads)
    if isinstance(rate, str):
        return None, rate
    pairs = TRAIN_PAIRS[scale.name] * scale.epochs
    hours = pairs / rate / 3600
    own = name.startswith("fit_h_dgsa_s")
    return hours, (
        f"{pairs:,} pairs at {rate:.0f} pairs/s, "
        f"{'measured' if own else 'the H DGSA rate'} (bench_training, {model} "
        f"model, CPU, {threads} threads; validation not included)"
    )


def matching_jobs(scale: Scale, seeds: int) -> list[Job]:
    """Tables 3-5: every model of the paper's ablation variants, per seed, each
    evaluated alone, and the zero-shot baselines evaluated once."""
    jobs = [eval_job("eval_baselines", None, scale, baselines=True)]
    for model, configs in scale.models.items():
        for seed in range(seeds):
            fit = f"fit_{model}_s{seed}"
            jobs += [
                fit_job(fit, configs, seed, scale),
                eval_job(f"eval_{fit}", fit, scale),
            ]
    return jobs


def feature_jobs(scale: Scale, seeds: int) -> list[Job]:
    """Table 10: L and H DGSA with each feature set (``configs/ablation``)."""
    jobs = []
    for model in ("l_dgsa", "h_dgsa"):
        for overlay in FEATURE_SETS:
            for seed in range(seeds):
                configs = (*scale.models[model], f"ablation/{overlay}.yaml")
                fit = f"fit_{model}_{overlay}_s{seed}"
                jobs += [
                    fit_job(fit, configs, seed, scale),
                    eval_job(f"eval_{fit}", fit, scale),
                ]
    return jobs


# ---------------------------------------------------------------------------
# results


def read_results(outcome: Outcome) -> dict:
    """`{group: {method: metrics}}` of a finished evaluation job.

    Raises:
        DataError: the job's results file is missing, too large or not its JSON.
    """
    path = Path(outcome.result or "") / "results.json"
    try:
        return json.loads(read_text(path, JSON_MAX_BYTES, what="results file"))[
            "results"
        ]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise DataError(f"not an evaluation's results ({e})", path=path) from None


def model_metrics(results: dict, group: str, allocator: str) -> dict:
    """The metrics of the one checkpoint's row with `allocator` in `group`."""
    (name,) = [k for k in results[group] if k.endswith(f"+ {allocator}")]
    return results[group][name]


def _cells(values: dict[str, list[float]]) -> dict[str, str]:
    return {k: format_interval(v) for k, v in values.items()}


def _table_md(title: str, rows: list[dict], seeds: int, note: str) -> str:
    head = (
        "| Method | Acc | Pr | Re | F1 | paper F1 | F1 − paper |\n"
        "|---|---|---|---|---|---|---|\n"
    )
    lines = [
        f"### {title}\n\n",  # a section of the page that includes it
        f"{note} Seeds: {seeds} (mean [95 % t-interval]).\n\n",
        head,
    ]
    for r in rows:
        diff, ref = r.get("diff"), r["paper_f1"]
        lines[-1] += (
            f"| {r['method']} | {r['accuracy']} | {r['precision']} | {r['recall']} "
            f"| {r['f1']} | {'—' if ref is None else f'{ref:.3f}'} "
            f"| {'—' if diff is None else f'{diff:+.3f}'} |\n"
        )
    return "".join(lines)


def _row(
    method: str, values: dict[str, list[float]], paper_row: paper.Metrics | None
) -> dict:
    f1 = float(np.mean(values["f1"]))
    return {
        "method": method,
        **_cells(values),
        "per_seed": values,
        "paper_f1": None if paper_row is None else paper_row[3],
        "paper": None if paper_row is None else dict(zip(paper.METRIC_KEYS, paper_row)),
        "diff": None if paper_row is None else round(f1 - paper_row[3], 4),
    }


def render_matching(
    outcomes: dict[str, Outcome], scale: Scale, seeds: int
) -> dict[str, tuple[str, dict]]:
    """Tables 3-5 from :func:`matching_jobs`' outcomes: `{number: (md, json)}`."""
    base = read_results(outcomes["eval_baselines"])
    evals = {
        (model, s): read_results(outcomes[f"eval_fit_{model}_s{s}"])
        for model in scale.models
        for s in range(seeds)
    }
    out = {}
    for group, number in GROUPS.items():
        if group not in base:
            continue
        rows = []
        for method, m in base[group].items():
            values = {k: [m[k]] for k in paper.METRIC_KEYS}
            row = paper.MATCHING[group].get(paper.ROW_OF_METHOD.get(method, method))
            rows.append(_row(method, values, row))
        for model, (label, allocs) in MODEL_ROWS.items():
            for alloc in allocs:
                values = {
                    k: [
                        model_metrics(evals[model, s], group, alloc)[k]
                        for s in range(seeds)
                    ]
                    for k in paper.METRIC_KEYS
                }
                name = label if model == "sgreg" else f"{label} + {alloc}"
                shown = f"{name}-style" if model == "sgreg" else name
                shown += f" ({scale.name})"
                rows.append(_row(shown, values, paper.MATCHING[group].get(name)))
        note = (
            f"`python -m sga.experiments run {number} --scale {scale.name}`: "
            "test F1 under the `paper` protocol (baselines' thresholds tuned on "
            "validation, the models' allocators their checkpoints' own). One fit "
            "gives a model's MNN and MCF rows."
        )
        title = f"Table {int(number)}: {GROUP_TITLES[group]}"
        out[number] = (
            _table_md(title, rows, seeds, note),
            {"title": title, "rows": rows},
        )
    return out


def render_features(
    outcomes: dict[str, Outcome], scale: Scale, seeds: int
) -> dict[str, tuple[str, dict]]:
    """Table 10 (cross-scan group, MNN rows) from :func:`feature_jobs`' outcomes."""
    rows = []
    for model, label in (
        ("l_dgsa", "Ours L DGSA + MNN"),
        ("h_dgsa", "Ours H DGSA + MNN"),
    ):
        for overlay, feats in FEATURE_SETS.items():
            res = [
                read_results(outcomes[f"eval_fit_{model}_{overlay}_s{s}"])
                for s in range(seeds)
            ]
            values = {
                k: [model_metrics(r, "cross", "MNN")[k] for r in res]
                for k in paper.METRIC_KEYS
            }
            name = f"{label}, {feats}"
            rows.append(
                _row(f"{name} ({scale.name})", values, paper.FEATURES.get(name))
            )
    note = (
        f"`python -m sga.experiments run 10 --scale {scale.name}`: cross-scan test F1, "
        "modality dropout off (configs/ablation)."
    )
    title = "Table 10: matching with different feature sources (cross-scan)"
    return {"10": (_table_md(title, rows, seeds, note), {"title": title, "rows": rows})}


def radar_jobs(scale: Scale, seeds: int) -> list[Job]:
    """The F2S radar plot: one evaluation of every model's seed-0 fit (the fits of
    :func:`matching_jobs`, shared), which draws the learned methods."""
    jobs, refs = [], []
    for model, configs in scale.models.items():
        jobs.append(fit_job(f"fit_{model}_s0", configs, 0, scale))
        label = MODEL_ROWS[model][0] + ("-style" if model == "sgreg" else "")
        refs += ["--ckpt", REF + jobs[-1].name, "--name", f"{label} ({scale.name})"]
    ev = eval_job("eval_radar_f2s", None, scale)
    return [*jobs, replace(ev, argv=(*ev.argv, *refs))]


def render_radar(
    outcomes: dict[str, Outcome], scale: Scale, seeds: int
) -> dict[str, tuple[str, dict]]:
    """The radar figure (``figure_radar_f2s.png``) and a page that shows it."""
    folder = Path(outcomes["eval_radar_f2s"].result or "")
    png = folder / "radar.png"
    if not png.is_file():
        raise DataError("the evaluation drew no radar plot", path=png)
    md = (
        "### Figure: F2S radar (cross-scan group)\n\n"
        f"`python -m sga.experiments run radar --scale {scale.name}`: accuracy, F1, "
        "parameters, training time per epoch and ms per pair of every learned "
        "model (seed 0), drawn by `python -m sga.evaluate`.\n\n"
        "![F2S radar](figure_radar_f2s.png)\n"
    )
    doc = {"title": "F2S radar", "files": {"figure_radar_f2s.png": str(png)}}
    return {"radar": (md, doc)}


@dataclass(frozen=True)
class Table:
    """A plan: its jobs at a scale, and how its results become tables."""

    numbers: tuple[str, ...]
    jobs: Callable[[Scale, int], list[Job]]
    render: Callable[[dict[str, Outcome], Scale, int], dict[str, tuple[str, dict]]]


PLANS = {
    "matching": Table(("03", "04", "05"), matching_jobs, render_matching),
    "features": Table(("10",), feature_jobs, render_features),
    "radar": Table(("radar",), radar_jobs, render_radar),
}
TABLES = {n: name for name, t in PLANS.items() for n in t.numbers}  # number -> plan


def select(names: Sequence[str]) -> tuple[list[str], list[str]]:
    """The plans that `names` (table numbers, ``all``) need, and the tables asked
    for that have no plan yet.

    Raises:
        ValueError: a name that is no table of the paper.
    """
    known = set(TABLES) | set(NOT_PLANNED)
    want: list[str] = []
    for n in names:
        n = n.zfill(2) if n.isdigit() else n
        if n == "all":
            want += sorted(known)
        elif n not in known:
            raise ValueError(
                f"no table {n!r}; choose from all, {', '.join(sorted(known))}"
            )
        else:
            want.append(n)
    plans = sorted({TABLES[n] for n in want if n in TABLES})
    return plans, sorted({n for n in want if n in NOT_PLANNED})


def write_tables(
    out: Path, tables: dict[str, tuple[str, dict]], meta: dict[str, Any]
) -> list[Path]:
    """`table_NN.md` and `.json` per table (`figure_NAME` for a figure), and the
    figures a table names in its ``files`` (crash-safe); the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for number, (md, doc) in tables.items():
        for name, src in doc.get("files", {}).items():  # figures, copied beside
            with atomic_write(out / name) as f:
                f.write(read_bytes(src, FIGURE_MAX_BYTES, what="figure"))
            written.append(out / name)
        for suffix, text in (
            (".md", md),
            (".json", json.dumps({**doc, **meta}, indent=1)),
        ):
            kind = "table" if number.isdigit() else "figure"
            path = out / f"{kind}_{number}{suffix}"
            with atomic_write(path, "w") as f:
                f.write(text)
            written.append(path)
    return written


def plan_hours(jobs: Sequence[Job]) -> dict[str, float]:
    """The estimated hours of `jobs` one after another, at the CPU rates their
    estimates name (those with one), and how many jobs have none."""
    hours = sum(j.hours for j in jobs if j.hours is not None)
    return {"hours": hours, "jobs_without_estimate": sum(j.hours is None for j in jobs)}
