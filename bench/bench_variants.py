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
[--only VARIANT ...]`` (every comparison when none is named; `--workers` runs
the fits and evaluations in one-thread processes; `--only` keeps these variants
and the first, the one the others are compared with; finished runs and
evaluations in `runs/bench_<NAME>` are reused).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import save  # noqa: E402
from variants import Job, checkpoint, compare, evaluate, model_f1, run_jobs  # noqa: E402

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


def run(
    name: str, seeds: list[int], workers: int = 1, only: list[str] | None = None
) -> None:
    """Train, evaluate and report one comparison (`bench/results/<name>.json`)."""
    runs = Path(f"runs/bench_{name}")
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
    jobs = [
        job
        for seed in seeds
        for variant, over in variants.items()
        for job in (
            Job(variant, seed, tuple(over), config),
            Job(variant, seed, tuple(over), config, tag=f"{variant}_s{seed}"),
        )
    ]
    run_jobs(runs, jobs, command, workers)  # then everything below is reused
    results = {}
    for seed in seeds:
        for variant, overrides in variants.items():
            ckpt = checkpoint(runs, variant, seed, overrides, config)
            results[variant, seed] = evaluate(runs, ckpt, f"{variant}_s{seed}", command)
    rows = []
    for allocator in ("MCF", "MNN"):
        f1: dict[tuple[str, str], list[float]] = {}
        for (variant, _), res in results.items():
            for group in res:
                f1.setdefault((variant, group), []).append(
                    model_f1(res, group, allocator)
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
    a = p.parse_args(argv)
    unknown = sorted(set(a.names) - set(COMPARISONS))
    if unknown:
        p.error(f"unknown comparisons {unknown}; choose from {list(COMPARISONS)}")
    for name in a.names or list(COMPARISONS):
        run(name, a.seeds, a.workers, a.only)
    return 0


if __name__ == "__main__":
    sys.exit(main())
