"""What every table plan shares: the scales, a fit and an evaluation as jobs, and
the results of finished jobs as rows beside the paper's numbers.

A scale (:data:`SCALES`: ``demo``, the `make demo` recipe's size on two CPU
cores, or ``paper``, the full-size models on the paper-size synthetic set) names
each model's configs and what a job asks of a machine; :func:`fit_job` and
:func:`eval_job` are ``python -m sga.fit`` and ``python -m sga.evaluate`` as
:class:`~sga.pipelines.jobs.Job` s; :func:`metric_row` is one table row with the
seeds' interval and the paper's number.
"""

from __future__ import annotations

import functools
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sga.data.errors import DataError
from sga.data.safe_files import JSON_MAX_BYTES, read_text
from sga.metrics.intervals import format_interval
from sga.pipelines.jobs import OUT, REF, Job, Outcome, Resources
from sga.report import paper_numbers as paper

# measured counts of training pairs per (scale, task): the pickles of the default
# synthetic set; bench/bench_synth_paper.py on the paper preset
TRAIN_PAIRS = {
    ("demo", "f2s"): 16_584,
    ("demo", "s2s"): 2_007,
    ("paper", "f2s"): 555_162,
    ("paper", "s2s"): 13_537,
    ("demo", "all"): 18_591,  # F2S + S2S: the default set trains no open-vocab
}
TASKS = ("f2s", "s2s", "all")  # the DataModule's TRAINING_TASKS (no Lightning here)
TRAINING_BENCH = Path("bench/results/training.json")  # bench/bench_training.py
RESULTS = Path("results")  # `sga.experiments run --out`: results/<scale>/table_NN.json
# ScanNet scans in the array layout for the registration tables (the shared
# fixtures beside a checkout; a user points --scans at their own)
SCANS = "../shared/data/scannet/scans"


@dataclass(frozen=True)
class Scale:
    """How big the experiments are: the configs of each model per training regime,
    extra arguments of every fit and evaluation, the epochs, and what a job asks
    of a machine.

    Each regime maps a model (``h_dgsa``, ...) to its ``--config`` files, in
    order: ``models`` its F2S fit, ``s2s`` its fit on S2S pairs (``fit_job``
    adds ``--data.task=s2s``), ``finetune`` its S2S fit started from the F2S one
    (``init_from``), ``joint`` its fit on all data (``--data.task=all``).
    """

    name: str
    models: dict[str, tuple[str, ...]]
    s2s: dict[str, tuple[str, ...]]
    finetune: dict[str, tuple[str, ...]]
    joint: dict[str, tuple[str, ...]]
    retrieval: tuple[str, ...]  # the CLS module's configs (started from a model)
    fit_args: tuple[str, ...]
    eval_args: tuple[str, ...]
    epochs: int
    fit_resources: Resources
    eval_resources: Resources
    seeds: int  # seeds of the tables that are not headline results
    scans: str = SCANS  # what sga.build makes the registration tables' dataset of
    configs: str = "configs"  # where config names resolve (sga.config's folder)


# the demo recipe of every model; at demo scale each regime trains the same
# configs (the S2S fits of H monitor demo.yaml's first allocator, MCF)
DEMO_MODELS = {
    "h_dgsa": ("demo.yaml",),
    "l_dgsa": ("demo_l.yaml",),
    "h_ffn": ("demo.yaml", "demo_variants/h_ffn.yaml"),
    "h_tgnn": ("demo.yaml", "demo_variants/h_tgnn.yaml"),
    "l_tgnn": ("demo_l.yaml", "demo_variants/l_tgnn.yaml"),
    "sgreg": ("demo_sgreg.yaml",),
}
DGSA = ("l_dgsa", "h_dgsa")  # the models of Tables 6-7, 11 and 12

SCALES = {
    "demo": Scale(
        "demo",
        DEMO_MODELS,
        DEMO_MODELS,
        {m: DEMO_MODELS[m] for m in DGSA},
        {m: DEMO_MODELS[m] for m in DGSA},
        ("demo_retrieval.yaml",),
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
        {  # the paper's S2S models use MNN only (its Table 8)
            "h_dgsa": ("s2s/h_dgsa_mnn.yaml",),
            "l_dgsa": ("s2s/l_dgsa_mnn.yaml",),
            "h_ffn": ("s2s/h_ffn_mnn.yaml",),
            "h_tgnn": ("s2s/h_tgnn_mnn.yaml",),
            "l_tgnn": ("s2s/l_tgnn_mnn.yaml",),
            "sgreg": ("s2s/sgreg.yaml",),
        },
        {
            "h_dgsa": ("f2s_to_s2s_finetune.yaml",),
            "l_dgsa": ("l_f2s_to_s2s_finetune.yaml",),
        },
        {"h_dgsa": ("joint_all.yaml",), "l_dgsa": ("l_joint_all.yaml",)},
        ("retrieval.yaml",),
        ("--data.synth_preset=paper",),
        ("--synth-preset", "paper"),
        30,
        Resources(cpus=8, gpus=1, mem_gb=64, timeout_min=48 * 60),
        Resources(cpus=8, gpus=1, mem_gb=32, timeout_min=4 * 60),
        3,
    ),
}


# ---------------------------------------------------------------------------
# jobs


def fit_job(
    name: str,
    configs: Sequence[str],
    seed: int,
    scale: Scale,
    overrides: Sequence[str] = (),
    task: str = "f2s",
) -> Job:
    """One fit of `configs` (stacked) with `seed` into its job folder, on the
    `task`'s training pairs (``s2s``: ``--data.task=s2s`` over the configs)."""
    if task not in TASKS:
        raise ValueError(f"task {task!r}: choose from {', '.join(TASKS)}")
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
        *(() if task == "f2s" else (f"--data.task={task}",)),
        *overrides,
    ]
    hours, basis = fit_estimate(name, scale, task)
    return Job(name, "sga.fit", tuple(argv), "fit", scale.fit_resources, hours, basis)


def eval_job(
    name: str,
    fit: str | None,
    scale: Scale,
    baselines: bool = False,
    protocol: str = "paper",
    extra: Sequence[str] = (),
    named: Sequence[tuple[str, str]] = (),
) -> Job:
    """`python -m sga.evaluate` of job `fit`'s checkpoint (None: the baselines
    alone; with `baselines` false, without them), and of the fits `named`
    (job name, method name) under their method names."""
    argv = ["--out", OUT, "--protocol", protocol, *scale.eval_args, *extra]
    if fit is not None:
        argv += ["--ckpt", REF + fit]
    if not baselines:
        argv.append("--baselines")  # an empty list: the checkpoint's rows only
    for job, method in named:
        argv += ["--ckpt", REF + job, "--name", method]
    hours, basis = recorded_estimate(name, scale)
    return Job(
        name, "sga.evaluate", tuple(argv), "run", scale.eval_resources, hours,
        basis or "",
    )  # fmt: skip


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


@functools.cache
def recorded_walls(scale: str) -> dict[str, float]:
    """Wall seconds of every job the recorded tables of `scale` ran
    (``jobs`` of ``results/<scale>/*.json``, a cached job's from its own run), by
    job name; files that are not such tables are passed over. Read once."""
    folder = RESULTS / scale
    walls: dict[str, float] = {}
    for path in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        try:
            doc = json.loads(read_text(path, JSON_MAX_BYTES, what="recorded table"))
        except (DataError, json.JSONDecodeError):
            continue
        jobs = doc.get("jobs") if isinstance(doc, dict) else None
        for name, job in (jobs or {}).items() if isinstance(jobs, dict) else ():
            wall = job.get("wall_s") if isinstance(job, dict) else None
            if isinstance(wall, int | float) and wall > 0:
                walls[str(name)] = float(wall)
    return walls


def recorded_estimate(name: str, scale: Scale) -> tuple[float | None, str | None]:
    """Hours of job `name` from its recorded run at `scale`, or (None, None)."""
    wall = recorded_walls(scale.name).get(name)
    if wall is None:
        return None, None
    return wall / 3600, f"measured: its recorded run, {RESULTS / scale.name}/"


OWN_FIT = re.compile(r"fit_h_dgsa_s\d+")  # the fits whose rate the bench measures


def _training_hours(scale: Scale, task: str) -> tuple[float, str] | str:
    """Hours of training alone of one fit, and its basis, or why there are none."""
    model = "demo" if scale.name == "demo" else "H"
    threads = min(2, scale.fit_resources.cpus)
    rate = training_rate(model, threads)
    if isinstance(rate, str):
        return rate
    if (scale.name, task) not in TRAIN_PAIRS:
        return f"no measured count of {task} training pairs at {scale.name}"
    pairs = TRAIN_PAIRS[scale.name, task] * scale.epochs
    return pairs / rate / 3600, (
        f"{pairs:,} {task.upper()} pairs at {rate:.0f} pairs/s (bench_training,"
        f" {model} model, CPU, {threads} threads)"
    )


def overhead_factor() -> tuple[float, int] | None:
    """Median of wall / training-only hours over the recorded demo H DGSA fits
    (what validation, the allocator search and start-up add), and their count."""
    train = _training_hours(SCALES["demo"], "f2s")
    walls = [w for n, w in recorded_walls("demo").items() if OWN_FIT.fullmatch(n)]
    if isinstance(train, str) or not walls:
        return None
    return float(np.median(walls)) / 3600 / train[0], len(walls)


def fit_estimate(name: str, scale: Scale, task: str) -> tuple[float | None, str]:
    """Hours of fit `name`, and how they were estimated, or (None, why).

    Measured where the recorded tables of the scale ran this job; otherwise the
    training bench's pairs/s of the scale's H DGSA model (the rate of the other
    models and of S2S pairs is taken from that one) times :func:`overhead_factor`,
    which adds validation, the allocator search and start-up as measured at demo
    scale (extrapolated at paper scale, where validation is a smaller share).
    """
    recorded = recorded_estimate(name, scale)
    if recorded[0] is not None:
        return recorded
    train = _training_hours(scale, task)
    if isinstance(train, str):
        return None, train
    hours, basis = train
    rate = (
        "measured" if task == "f2s" and OWN_FIT.fullmatch(name) else "the H DGSA rate"
    )
    factor = overhead_factor()
    if factor is None:
        return hours, f"{basis}, {rate}; validation not included (no recorded demo fit)"
    f, n = factor
    return hours * f, (
        f"{basis}, {rate}; x {f:.1f} for validation and start-up, the median of"
        f" {n} recorded demo H DGSA fits' wall over their training estimate"
        + ("" if scale.name == "demo" else " (extrapolated)")
    )


# ---------------------------------------------------------------------------
# results


def read_job_results(outcome: Outcome, filename: str, key: str = "results") -> dict:
    """The `key` entry of the JSON file `filename` a finished job wrote.

    Raises:
        DataError: the file is missing, too large or not an sga results file.
    """
    path = Path(outcome.result or "") / filename
    try:
        return json.loads(read_text(path, JSON_MAX_BYTES, what="results file"))[key]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise DataError(f"not an evaluation's results ({e})", path=path) from None


def read_group(
    outcome: Outcome,
    group: str,
    filename: str = "results.json",
    key: str = "results",
) -> dict:
    """Test group `group`'s entry of a finished job's results.

    Raises:
        DataError: the file is not a results file, or it has no such group.
    """
    res = read_job_results(outcome, filename, key)
    if group not in res:
        raise DataError(
            f"no {group} test group in the results (it has {', '.join(res) or 'none'})",
            path=Path(outcome.result or "") / filename,
        )
    return res[group]


def read_results(outcome: Outcome) -> dict:
    """`{group: {method: metrics}}` of a finished ``sga.evaluate`` job."""
    return read_job_results(outcome, "results.json")


def model_metrics(results: dict, group: str, allocator: str) -> dict:
    """The metrics of the one checkpoint's row with `allocator` in `group`."""
    (name,) = [k for k in results[group] if k.endswith(f"+ {allocator}")]
    return results[group][name]


def intervals(values: dict[str, list[float]]) -> dict[str, str]:
    """Each metric's per-seed values as ``mean [95 % t-interval]``."""
    return {k: format_interval(v) for k, v in values.items()}


def metrics_table_md(title: str, rows: list[dict], seeds: int, note: str) -> str:
    """A matching table (Acc, Pr, Re, F1, the paper's F1, the difference) of
    :func:`metric_row` rows, as a section of the page that includes it."""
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


def metric_row(
    method: str, values: dict[str, list[float]], paper_row: paper.Metrics | None
) -> dict:
    """One matching row: each metric's seeds as an interval, the paper's row and
    the F1 difference to it (None where the paper has no such row)."""
    f1 = float(np.mean(values["f1"]))
    return {
        "method": method,
        **intervals(values),
        "per_seed": values,
        "paper_f1": None if paper_row is None else paper_row[3],
        "paper": None if paper_row is None else dict(zip(paper.METRIC_KEYS, paper_row)),
        "diff": None if paper_row is None else round(f1 - paper_row[3], 4),
    }
