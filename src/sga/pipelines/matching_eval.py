"""Evaluation of checkpoints and zero-shot baselines on the test groups.

B: pairs, M/N: nodes of graph 0/1. Library functions: tuning on validation
(Optuna), per-group metrics, F1 by frame size; ``python -m sga.evaluate`` is the
command around :func:`run_evaluation`. One file past 500 lines on purpose: one
evaluation (tuning, per-group metrics, the bins of its tables) read top-down.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sga.allocators import allocate
from sga.allocators.dispatch import DEFAULT_PARAMS as ALLOCATOR_DEFAULTS
from sga.allocators.tuning import TUNE_TRIALS, f1_of, tune
from sga.data.datamodule import ScanNetSGDataModule
from sga.data.durable import atomic_write
from sga.data.errors import DataError
from sga.data.io import write_json
from sga.data.pair import dense_batch, pair_count, rebuild_edges, remove_modalities
from sga.metrics import MatchingMetrics
from sga.metrics.matching import (
    DEFAULT_EMPTY,
    EMPTY,
    EMPTY_MEANING,
    check_empty,
    matching_metrics_per_sample,
)
from sga.models.baselines import BASELINE_MODALITIES, default_threshold, run_baseline
from sga.pipelines.aligner import Aligner
from sga.report.plots import overlap_plot, radar_plot
from sga.report.tables import (
    conventions_markdown,
    m2o_markdown,
    matching_tables_markdown,
    models_markdown,
    overlap_markdown,
    size_markdown,
)

BASELINES = {
    "vlm": "VLM CosSim",
    "bert": "Bert CosSim",
    "vlm_bert": "VLM+Bert CosSim",
    "roman": "ROMAN-style",
}


SIZE_BINS = ((0, 2), (3, 3), (4, 5), (6, 8), (9, None))  # nodes of graph 0
# how the allocators of our models are set: "paper" = the checkpoint's own values
# (the appendix: MNN 0.2 for H, 0.1 for L; MCF tau 0.3, K 5, C_unm 2, lambda 1),
# "tuned" = Optuna on validation with the baselines' budget; the zero-shot
# baselines' thresholds are tuned under both (the paper, Sec. 5.1)
PROTOCOLS = ("paper", "tuned")


Method = Callable[[Any, dict[str, torch.Tensor]], torch.Tensor]


def baseline_method(name: str, **params: Any) -> Method:
    """A zero-shot baseline as `(batch, dense) -> matches0 [B, M]`."""
    return lambda batch, dense: run_baseline(name, dense, **params)


def _allocate(alloc: str, s: torch.Tensor, d: dict, params: dict) -> torch.Tensor:
    return allocate(alloc, s, d["pos0"], d["pos1"], d["mask0"], d["mask1"], **params)


def _study(study_dir: Path, name: str) -> Any:
    """A saved, reusable Optuna study maximising F1 (`study_dir/optuna.db`)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study_dir.mkdir(parents=True, exist_ok=True)
    return optuna.create_study(
        study_name=name,
        direction="maximize",
        storage=f"sqlite:///{study_dir / 'optuna.db'}",
        load_if_exists=True,
        sampler=optuna.samplers.TPESampler(seed=0),
    )


def _optimize(study: Any, objective: Callable, n_trials: int) -> dict:
    """Run the trials a reused study still lacks; return the best parameters."""
    remaining = max(n_trials - len(study.trials), 0)
    if remaining:
        study.optimize(objective, n_trials=remaining)
    return dict(study.best_params)


def tune_allocators(
    model: torch.nn.Module,
    batches: list,
    allocators: list[str],
    n_trials: int,
    study_dir: Path,
    name: str,
    defaults: dict[str, dict],
    empty: str = DEFAULT_EMPTY,
) -> dict[str, dict]:
    """Optuna search of the allocator parameters for F1 on validation `batches`
    (samples with nothing to find scored by `empty`).

    The model runs once per validation batch; trials re-run only the allocator.
    MNN: the threshold; MCF: tau, c_unmatched and lambda (k, max_iter as paper;
    the search space is :data:`sga.allocators.tuning.SPACE`).
    """
    with torch.no_grad():
        cached = []
        for batch in batches:
            out, d = model(batch)
            cached.append((out["log_assignment"].exp(), d))
    return {
        alloc: tune(
            alloc,
            cached,
            n_trials,
            start=defaults[alloc],
            empty=empty,
            study=_study(study_dir, f"{name}-{alloc}"),
        )[0]
        for alloc in allocators
    }


def load_checkpoint(ckpt: str) -> tuple[Any, dict[str, Any]]:
    """An :class:`~sga.pipelines.aligner.Aligner` and its info (name from the run
    folder, parameter count, training time per epoch when the checkpoint recorded
    it)."""

    aligner = Aligner.load(ckpt)
    path = Path(ckpt)
    name = (
        f"{path.parents[2].name}/{path.parents[1].name}"
        if path.parent.name == "checkpoints"
        else path.stem
    )
    info = {
        "params_m": sum(p.numel() for p in aligner.model.parameters()) / 1e6,
        "train_epoch_time_s": aligner.config.get("train_epoch_time_s"),
        "train_pairs_per_epoch": aligner.config.get("train_pairs_per_epoch"),
        "name": name,
    }
    return aligner, info


def own_edges(
    aligner: Any, data_edges: tuple[int, float | None] | None
) -> Callable[[Any], Any]:
    """batch -> batch with the checkpoint's own kNN edges: unchanged when the data
    were built with the checkpoint's `(k, max_dist)` (or `data_edges` is None),
    rebuilt otherwise (:func:`sga.data.pair.rebuild_edges`)."""
    own = (aligner.k, aligner.max_dist)
    if data_edges is None or tuple(data_edges) == own:
        return lambda batch: batch
    return lambda batch: rebuild_edges(batch, *own)


def model_methods(
    aligner: Any,
    name: str,
    allocators: list[str],
    params: dict[str, dict] | None = None,
    data_edges: tuple[int, float | None] | None = None,
) -> dict[str, Method]:
    """An aligner's model with each allocator (time per pair includes the forward).

    `data_edges` is the `(k, max_dist)` the batches' edges were built with; when
    the checkpoint was trained with other values, each batch's edges are rebuilt
    with the checkpoint's (the time then includes that too).
    """
    model = aligner.model
    params = params or {}
    edges = own_edges(aligner, data_edges)

    def scores(batch: Any) -> tuple:
        # no caching across allocators: each method's time includes the forward
        with torch.no_grad():
            out, dense = model(edges(batch))
        return out["log_assignment"].exp(), dense

    def make(alloc: str) -> Method:
        p = params.get(alloc, aligner.allocators.get(alloc, {}))

        def run(batch: Any, _dense: dict) -> torch.Tensor:
            s, d = scores(batch)
            return _allocate(alloc, s, d, p)

        return run

    return {f"{name} + {a.upper()}": make(a) for a in allocators}


def evaluate_loader(
    methods: dict[str, Method], loader: Any, empty: str = DEFAULT_EMPTY
) -> dict[str, dict]:
    """Metrics under the convention `empty`, the F1 under every convention
    (``f1_<convention>``), per-sample F1/accuracy (with overlap ratio and whether
    the sample had nothing to find and predicted nothing: ``blank``) and time
    per method."""
    check_empty(empty)
    by_empty = {n: {e: MatchingMetrics(empty=e) for e in EMPTY} for n in methods}
    per_sample: dict[str, dict[str, list]] = {
        n: {"f1": [], "accuracy": [], "overlap": [], "n0": [], "blank": []}
        for n in methods
    }
    elapsed = dict.fromkeys(methods, 0.0)
    n_pairs = 0
    for batch in loader:
        dense = dense_batch(batch)
        n_pairs += pair_count(batch)
        for name, fn in methods.items():
            t = time.perf_counter()
            pred = fn(batch, dense)
            elapsed[name] += time.perf_counter() - t
            for m in by_empty[name].values():
                m.update(pred, dense["matches0"], dense["mask0"])
            ps = matching_metrics_per_sample(
                pred, dense["matches0"], dense["mask0"], empty=empty
            )
            blank = (ps["tp"] + ps["fp"] + ps["fn"]) == 0
            per_sample[name]["blank"] += blank.tolist()
            per_sample[name]["f1"] += ps["f1"].tolist()
            per_sample[name]["accuracy"] += ps["accuracy"].tolist()
            per_sample[name]["overlap"] += batch.overlap_ratio.tolist()
            per_sample[name]["n0"] += dense["mask0"].sum(1).tolist()
    out = {}
    for name in methods:
        vals = {k: float(v) for k, v in by_empty[name][empty].compute().items()}
        for e, m in by_empty[name].items():
            vals[f"f1_{e}"] = float(m.compute()["f1"])
        ps = per_sample[name]
        vals["n_blank"] = sum(b and n > 0 for b, n in zip(ps["blank"], ps["n0"]))
        vals["ms_per_pair"] = 1e3 * elapsed[name] / max(n_pairs, 1)
        out[name] = {"metrics": vals, "per_sample": per_sample[name]}
    return out


def tune_threshold(
    name: str,
    dense: list[dict],
    n_trials: int,
    study_dir: Path,
    tag: str = "",
    empty: str = DEFAULT_EMPTY,
) -> float:
    """Optuna search of a baseline's threshold for F1 on validation `dense`
    batches (outputs of :func:`sga.data.pair.dense_batch`; saved study
    `baseline-<name><tag>`)."""

    study = _study(study_dir, f"baseline-{name}{tag}")

    def objective(trial: Any) -> float:
        thr = trial.suggest_float("threshold", 0.0, 1.0)
        return f1_of([(run_baseline(name, d, threshold=thr), d) for d in dense], empty)

    return float(_optimize(study, objective, n_trials)["threshold"])


def _bin_label(lo: int, hi: int | None) -> str:
    if hi is None:
        return f"{lo}+"
    return f"≤{hi}" if lo == 0 else f"{lo}" if lo == hi else f"{lo}-{hi}"


def size_bins(per_sample: dict[str, list]) -> list[dict]:
    """Mean per-sample F1 and sample count per bin of graph-0 size (SIZE_BINS)."""
    n0 = np.asarray(per_sample["n0"], dtype=np.int64)
    f1 = np.asarray(per_sample["f1"], dtype=np.float64)
    out = []
    for lo, hi in SIZE_BINS:
        sel = n0 >= lo if hi is None else (n0 >= lo) & (n0 <= hi)
        out.append(
            {
                "nodes": _bin_label(lo, hi),
                "samples": int(sel.sum()),
                "f1": _nanmean(f1[sel]),
            }
        )
    return out


def _nanmean(x: np.ndarray) -> float:
    """Mean over the defined values (NaN when none)."""
    x = x[~np.isnan(x)]
    return float(x.mean()) if x.size else float("nan")


def overlap_bins(per_sample: dict[str, list], empty: str, bins: int = 10) -> list[dict]:
    """Mean F1 and accuracy per overlap-ratio bin (the paper's S2S line plot), F1
    of the blank samples scored by convention `empty` (:data:`EMPTY`)."""
    check_empty(empty)
    ov = np.asarray(per_sample["overlap"], dtype=np.float64)
    f1 = np.asarray(per_sample["f1"], dtype=np.float64).copy()
    blank = np.asarray(per_sample["blank"], dtype=bool)
    f1[blank] = {"skip": np.nan, "one": 1.0, "zero": 0.0}[empty]
    acc = np.asarray(per_sample["accuracy"], dtype=np.float64)
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.digitize(ov, edges) - 1, 0, bins - 1)
    return [
        {
            "overlap": f"{edges[i]:.1f}-{edges[i + 1]:.1f}",
            "samples": int((which == i).sum()),
            "blank": int(blank[which == i].sum()),
            "f1": _nanmean(f1[which == i]),
            "accuracy": _nanmean(acc[which == i]),
        }
        for i in range(bins)
    ]


def _chain(loaders: list) -> list:
    return [b for loader in loaders for b in loader]


class _Without:
    """A loader whose batches lack modalities `names` in both graphs
    (:func:`sga.data.pair.remove_modalities`)."""

    def __init__(self, loader: Any, names: Sequence[str]) -> None:
        self.loader, self.names, self.dataset = loader, tuple(names), loader.dataset

    def __iter__(self) -> Any:
        for batch in self.loader:
            yield remove_modalities(batch, self.names)

    def __len__(self) -> int:
        return len(self.loader)


@torch.no_grad()
def run_evaluation(
    ckpts: Sequence[str],
    out: str | Path = "runs/eval",
    data_root: str | None = None,
    task: str = "f2s",
    baselines: Sequence[str] = tuple(BASELINES),
    synth_preset: str = "default",
    allocators: Sequence[str] = ("mnn", "mcf"),
    tune_trials: int = TUNE_TRIALS,
    max_pairs: int | None = None,
    batch_size: int = 64,
    split: str = "test",
    command: str = "sga.pipelines.matching_eval.run_evaluation",
    without: Sequence[str] = (),
    protocol: str = "paper",
    empty: str = DEFAULT_EMPTY,
    names: Sequence[str] = (),
) -> tuple[dict, str]:
    """Evaluate checkpoints and baselines; write results.md/json (and plots) in `out`.

    Baseline thresholds are tuned with Optuna on validation (``tune_trials``
    trials; 0 = their defaults); under ``protocol="tuned"`` the models'
    allocator parameters are tuned the same way, from the checkpoint's own values
    (the first trial), under ``"paper"`` they are the checkpoint's own
    (:data:`PROTOCOLS`). `split` is reported. Without
    `data_root`, the synthetic set of `synth_preset` is generated (or reused).
    `without` removes modalities (``"vl"``, ``"text"``) from both graphs of every
    validation and test pair; the baselines that read one are left out (said in
    the tables' header), and a model must read absent features
    (``learn_missing``). `empty` is the convention for samples with nothing to
    find and nothing predicted (:mod:`sga.metrics.matching`); the F1 under each
    convention is reported beside it (``f1_skip``, ``f1_one``, ``f1_zero``, and
    per overlap bin for S2S). `names` gives the checkpoints' method names, in
    order (default: each one's run folder).

    Returns:
        The summary `{group: {method: metrics}}` and the Markdown tables.

    Raises:
        DataError: unreadable or untrusted checkpoints or data.
    """

    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
    if protocol == "tuned" and tune_trials <= 0:
        raise ValueError("protocol 'tuned' needs tune_trials > 0")
    if names and len(names) != len(ckpts):
        raise ValueError(f"{len(names)} names for {len(ckpts)} checkpoints")
    check_empty(empty)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    dm = ScanNetSGDataModule(
        root=data_root,
        task=task,
        batch_size=batch_size,
        max_eval_pairs=max_pairs,
        synth_preset=synth_preset,
    )
    dm.prepare_data()
    dm.setup("test")
    thresholds = {}
    skipped = [b for b in baselines if set(BASELINE_MODALITIES[b]) & set(without)]
    # studies of another condition are not reused (the studies' names say which)
    tag = "".join(f"-without-{m}" for m in sorted(without))
    tag += f"-empty-{empty}"  # F1 under another convention is another objective
    baselines = [b for b in baselines if b not in skipped]
    val_loaders = [_Without(x, without) for x in dm.val_dataloader()]
    val_batches = _chain(val_loaders) if tune_trials > 0 else []
    val_dense = [dense_batch(b) for b in val_batches]
    for b in baselines:
        thresholds[b] = (
            tune_threshold(b, val_dense, tune_trials, out / "studies", tag, empty)
            if tune_trials > 0
            else default_threshold(b)
        )
    methods: dict[str, Method] = {
        BASELINES[b]: baseline_method(b, threshold=thresholds[b]) for b in baselines
    }
    infos, alloc_params = {}, {}
    defaults = ALLOCATOR_DEFAULTS
    for k, ckpt in enumerate(ckpts):
        aligner, info = load_checkpoint(ckpt)
        name = info["name"] = names[k] if names else info["name"]
        unread = set(without) & set(aligner.model.modalities)
        if unread and not aligner.model.learn_missing:
            raise DataError(
                f"trained without modality dropout: cannot be evaluated without "
                f"{', '.join(sorted(unread))} (train with modality_dropout)",
                path=ckpt,
                field="encoder.init_args.learn_missing",
            )
        own = {a: {**defaults[a], **aligner.allocators.get(a, {})} for a in allocators}
        if protocol == "tuned" and tune_trials > 0:
            # the search continues from the checkpoint's own values (its first
            # trial), as the fit's search continues from one epoch to the next;
            # its study is named by them, so another start is another study
            start = hashlib.sha256(json.dumps(own, sort_keys=True).encode())
            edges = own_edges(aligner, (dm.k, dm.max_dist))
            alloc_params[name] = tune_allocators(
                aligner.model,
                [edges(b) for b in val_batches],
                allocators,
                tune_trials,
                out / "studies",
                f"{name}{tag}-from-{start.hexdigest()[:12]}",
                own,
                empty,
            )
        else:
            alloc_params[name] = own
        methods.update(
            model_methods(
                aligner, name, allocators, alloc_params[name], (dm.k, dm.max_dist)
            )
        )
        infos[name] = info
    results = {}
    loaders = (
        [_Without(x, without) for x in dm.test_dataloader()]
        if split == "test"
        else val_loaders
    )
    for name, loader in zip(dm.group_names(split), loaders):
        results[name] = evaluate_loader(methods, loader, empty)
        print(f"evaluated {name}: {len(loader.dataset)} pairs", flush=True)
    by_size = {
        g: {n: size_bins(m["per_sample"]) for n, m in ms.items()}
        for g, ms in results.items()
        if g != "subscan"
    }
    by_overlap = {
        e: {n: overlap_bins(m["per_sample"], e) for n, m in results["subscan"].items()}
        for e in EMPTY
        if "subscan" in results
    }
    md = (
        matching_tables_markdown(results)
        + conventions_markdown(results, empty)
        + overlap_markdown(by_overlap)
        + m2o_markdown(results)
        + size_markdown(by_size)
        + models_markdown(infos)
    )
    header = (
        f"# Evaluation\n\ncommand: `{command}`\n\n"
        f"protocol: {protocol} (allocators of the models: "
        + ("tuned on validation" if protocol == "tuned" else "the checkpoints' own")
        + ")\n\n"
        f"samples with nothing to find and nothing predicted: {empty} "
        f"({EMPTY_MEANING[empty]})\n\n"
        f"data: {dm.data_root}\n\nbaseline thresholds (Optuna on validation,"
        f" {tune_trials} trials): "
        f"{json.dumps({k: round(v, 3) for k, v in thresholds.items()})}\n\n"
        f"allocator parameters: {json.dumps(alloc_params)}\n\n"
    )
    if without:
        header += (
            f"features removed from both graphs: {', '.join(without)}"
            f" (baselines left out: {', '.join(skipped) or 'none'})\n\n"
        )
    with atomic_write(out / "results.md", "w") as f:
        f.write(header + md)
    summary = {g: {n: m["metrics"] for n, m in ms.items()} for g, ms in results.items()}
    radar = {}
    if infos:  # the learned methods on the cross-scan group (the paper's radar)
        group = "cross" if "cross" in results else next(iter(results))
        scales = radar_plot(results[group], infos, out / "radar.png")
        radar = {"group": group, "scales": scales}
    write_json(
        out / "results.json",
        {
            "protocol": protocol,
            "empty": empty,
            "thresholds": thresholds,
            "allocator_params": alloc_params,
            "models": infos,
            "results": summary,
            "f1_by_frame_size": by_size,
            "s2s_by_overlap": by_overlap,
            "data_root": str(dm.data_root),
            "without": list(without),
            "skipped_baselines": skipped,
            "radar": radar,
        },
    )
    if "subscan" in results:
        overlap_plot(by_overlap[empty], out / "s2s_overlap.png")
    return summary, md
