"""Demo variants side by side: train each variant of a comparison per seed,
evaluate as `make demo` does (the `paper` protocol, every feature), report test
F1 per group with MCF and MNN (mean over seeds, 95 % t-interval) and the
difference of the first variant minus each other one.

Comparisons (:data:`COMPARISONS`):

- ``matchability``: `configs/demo.yaml` (LightGlue3D with LightGlue's
  matchability dustbins `log sig(-z)`, the default) vs the same with
  ``dustbins: complement`` (`log(1 - sum)`, sga's form before checkpoint
  format 4); about 35 min per variant and seed on this 2-core Xeon;
- ``features``: the feature ablation of the paper's Table 10 on the L demo
  (`configs/ablation/*.yaml` overlays, modality dropout off): every feature
  (f_vl + f_t + f_g) vs f_vl, f_vl + f_t and f_vl + f_g;
- ``graph``: the scene graph's edges on the L demo: sga's default kNN (k = 4
  within 3 m) vs k = 4 within 2 m, the radius a figure caption of the paper
  gives, and vs k = 16 within 3 m, which keeps 97 % of the real ScanNet-SG
  map's edges (`bench/bench_graph_edges.py`; its mean degree is 14). A DGSA
  layer at k = 16 costs about 6x the k = 4 one (`bench/bench_dgsa_pairs.py`),
  and its fit took 18 min on two CPU cores (k = 4: about 8);
- ``l_loss``: `configs/demo_l.yaml` (matcher L trained with InfoNCE, the
  paper's loss, the default; its dustbin thresholds stay at 0.5, since InfoNCE
  gives them no gradient) vs InfoNCE + 0.1 x assignment NLL with learnable
  thresholds;
- ``budget``, ``width``, ``prior``: the demo recipe (`configs/demo.yaml`) at 1x,
  2x and 4x its training epochs, at width 256, and without the zero-shot prior
  (docs/demo_analysis.md).

Run: ``python bench/bench_variants.py [NAME ...] [--seeds 0 1 2] [--workers 2]
[--launcher local|slurm]`` ``[--only VARIANT ...]`` (every comparison when none is
named). The fits and evaluations are jobs of :mod:`sga.pipelines.jobs` on
submitit (`--workers` jobs at a time locally, one thread each when more than
one), cached in `runs/bench_<NAME>/jobs` by their command's hash; a failed job is
retried once, then reported. `--only` keeps these variants and the first, the
one the others are compared with.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import save  # noqa: E402
from sga.metrics.intervals import format_interval  # noqa: E402
from sga.pipelines.jobs import Job, Resources, launch  # noqa: E402
from sga.pipelines.plans.common import (  # noqa: E402
    SCALES,
    eval_job,
    fit_job,
    model_metrics,
    read_results,
)

# name -> (config, {variant: overrides}); the first variant is the default
COMPARISONS: dict[str, tuple[str, dict[str, list[str]]]] = {
    "matchability": (
        "demo.yaml",
        {
            "matchability": [],
            "complement": ["--model.init_args.matcher.init_args.dustbins=complement"],
        },
    ),
    # the paper's Table 10 on the L demo: which features the encoder reads
    "features": (
        "demo_l.yaml",
        {
            name: ["--config", f"ablation/{name}.yaml"]
            for name in ("vl_t_g", "vl", "vl_t", "vl_g")
        },
    ),
    # the scene graph's edges (README, "Graph construction"): --data.k/max_dist
    "graph": (
        "demo_l.yaml",
        {
            "k4_3m": [],
            "k4_2m": ["--data.k=4", "--data.max_dist=2.0"],
            "k16_3m": ["--data.k=16", "--data.max_dist=3.0"],
        },
    ),
    "l_loss": (
        "demo_l.yaml",
        {
            "infonce": [],
            "infonce+nll": [
                "--model.init_args.loss.init_args.assignment_weight=0.1",
                "--model.init_args.matcher.init_args.learn_dustbin=true",
            ],
        },
    ),
    # the analysis of the demo recipe (docs/demo_analysis.md): training budget,
    # width and the zero-shot prior, each against `make demo`'s config
    "budget": (
        "demo.yaml",
        {
            "epochs3": [],
            "epochs6": ["--trainer.max_epochs=6"],
            "epochs12": ["--trainer.max_epochs=12"],
        },
    ),
    "width": (
        "demo.yaml",
        {
            "width128": [],
            "width256": [
                "--model.init_args.encoder.init_args.width=256",
                "--model.init_args.encoder.init_args.out_dim=256",  # matcher: linked
            ],
        },
    ),
    "prior": (
        "demo.yaml",
        {
            "prior": [],
            "no_prior": ["--model.init_args.matcher.init_args.zero_shot_prior=false"],
        },
    ),
}


def compare(
    f1: dict[tuple[str, str], list[float]], a: str, b: str, label: str
) -> list[dict]:
    """Rows `method, <group>..., mean` for variants `a` and `b` of
    `f1[(variant, group)]` (one value per seed), then the row `label` = a - b."""
    groups = sorted({g for _, g in f1})
    rows = []
    for v in (a, b):
        row = {"method": v, **{g: format_interval(f1[v, g]) for g in groups}}
        row["mean"] = format_interval(np.mean([f1[v, g] for g in groups], axis=0))
        rows.append(row)
    diff = {g: np.subtract(f1[a, g], f1[b, g]) for g in groups}
    rows.append(
        {
            "method": label,
            **{g: format_interval(diff[g]) for g in groups},
            "mean": format_interval(np.mean([diff[g] for g in groups], axis=0)),
        }
    )
    return rows


def variant_jobs(
    config: str, variant: str, overrides: list[str], seed: int, threads: int
) -> tuple[Job, Job]:
    """The fit of one variant and seed (its `--config` overlays stacked on
    `config`) and its evaluation as `make demo` does, on `threads` threads."""
    configs, rest, it = [config], [], iter(overrides)
    for a in it:
        if a == "--config":
            configs.append(next(it))
        else:
            rest.append(a)
    scale = SCALES["demo"]
    scale = dataclasses.replace(
        scale,
        fit_resources=dataclasses.replace(scale.fit_resources, cpus=threads),
        eval_resources=dataclasses.replace(scale.eval_resources, cpus=threads),
    )
    fit = fit_job(f"fit_{variant}_s{seed}", configs, seed, scale, rest)
    return fit, eval_job(f"eval_{variant}_s{seed}", fit.name, scale, baselines=True)


def run(
    name: str,
    seeds: list[int],
    workers: int = 1,
    only: list[str] | None = None,
    launcher: str = "local",
) -> None:
    """Train, evaluate and report one comparison (`bench/results/<name>.json`)."""
    config, variants = COMPARISONS[name]
    first, *others = list(variants)
    command = f"python bench/bench_variants.py {name} --seeds " + " ".join(
        map(str, seeds)
    )
    if only:
        unknown = sorted(set(only) - set(variants))
        if unknown:
            raise SystemExit(f"{name} has no variants {unknown}: {list(variants)}")
        others = [v for v in others if v in only]
        variants = {v: variants[v] for v in [first, *others]}
        command += " --only " + " ".join(only)
    threads = 1 if workers > 1 else Resources().cpus
    jobs = [
        job
        for seed in seeds
        for variant, over in variants.items()
        for job in variant_jobs(config, variant, over, seed, threads)
    ]
    outcomes = {
        o.name: o for o in launch(jobs, f"runs/bench_{name}", launcher, workers)
    }
    bad = [o for o in outcomes.values() if o.status in ("failed", "blocked")]
    if bad:
        raise SystemExit(
            f"{name}: {len(bad)} jobs did not finish: "
            + "; ".join(f"{o.name} {o.status}: {o.error[-300:]}" for o in bad)
        )
    results = {
        (variant, seed): read_results(outcomes[f"eval_{variant}_s{seed}"])
        for seed in seeds
        for variant in variants
    }
    rows = []
    for allocator in ("MCF", "MNN"):
        f1: dict[tuple[str, str], list[float]] = {}
        for (variant, _), res in results.items():
            for group in res:
                f1.setdefault((variant, group), []).append(
                    model_metrics(res, group, allocator)["f1"]
                )
        done = set()
        for other in others:
            for row in compare(f1, first, other, f"{first} - {other}"):
                if row["method"] not in done:  # `first` once, then each other
                    rows.append({"allocator": allocator, **row})
                    done.add(row["method"])
    save(name, rows, command)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("names", nargs="*", help=f"of {list(COMPARISONS)} (all)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="processes of one thread each for the fits and evaluations",
    )
    p.add_argument("--only", nargs="+", default=None, help="variants to run")
    p.add_argument("--launcher", default="local", choices=["local", "slurm", "debug"])
    a = p.parse_args(argv)
    unknown = sorted(set(a.names) - set(COMPARISONS))
    if unknown:
        p.error(f"unknown comparisons {unknown}; choose from {list(COMPARISONS)}")
    for name in a.names or list(COMPARISONS):
        run(name, a.seeds, a.workers, a.only, a.launcher)
    return 0


if __name__ == "__main__":
    sys.exit(main())
