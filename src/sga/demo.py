"""`make demo`: synthetic ScanNet-SG, its statistics, a short fit, an evaluation.

Run `python -m sga.demo [--config demo.yaml] [--task all] [--out runs/demo]`.

The recipe trains `demo.yaml` on the F2S and S2S training pairs together
(`--data.task=all`, the paper's Table 12 regime): on 3 seeds it beats every
zero-shot baseline by >= 0.05 F1 on each test group, where F2S pairs alone fall
short on self-scan pairs (docs/evaluation.md, "Results of make demo").
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sga.data.datamodule import TRAINING_TASKS, ScanNetSGDataModule
from sga.data.stats import main as stats_main
from sga.evaluate import main as eval_main
from sga.fit import main as fit_main

DEMO_TASK = "all"  # the training pairs of the make demo recipe


def main(argv: list[str] | None = None) -> None:
    """Run the main job end to end on the embedded default."""
    p = argparse.ArgumentParser(prog="python -m sga.demo", description=__doc__)
    p.add_argument("--config", default="demo.yaml", help="training config")
    p.add_argument("--out", default="runs/demo", help="evaluation output folder")
    p.add_argument(
        "--task",
        default=DEMO_TASK,
        choices=TRAINING_TASKS,
        help="training pairs: f2s, s2s or both (all)",
    )
    p.add_argument("--max-epochs", type=int, default=None)
    args = p.parse_args(argv)

    dm = ScanNetSGDataModule()
    print(f"[1/4] synthetic ScanNet-SG (default preset) -> {dm.data_root}", flush=True)
    dm.prepare_data()
    print("[2/4] dataset statistics", flush=True)
    stats_main([str(dm.data_root)])

    fit_args = ["fit", "--config", args.config, f"--data.task={args.task}"]
    print(f"[3/4] short fit: python -m sga.fit {' '.join(fit_args)}", flush=True)
    if args.max_epochs is not None:
        fit_args.append(f"--trainer.max_epochs={args.max_epochs}")
    cli = fit_main(fit_args)
    ckpt = (
        cli.trainer.checkpoint_callback.best_model_path
        or cli.trainer.checkpoint_callback.last_model_path
    )
    print(f"      checkpoint: {ckpt}", flush=True)

    print(
        "[4/4] evaluation: checkpoint + zero-shot baselines on the test groups",
        flush=True,
    )

    out = Path(args.out)
    eval_main(["--ckpt", ckpt, "--out", str(out)])
    print(
        f"\ncheckpoint: {ckpt}\nresults:    {out / 'results.md'} "
        f"(+ results.json, plots)",
        flush=True,
    )


if __name__ == "__main__":
    sys.exit(main())
