"""`python -m sga.evaluate`: checkpoints + zero-shot baselines on the test groups.

Writes `results.md` (the paper's Acc/Pr/Re/F1 tables per test group, best in
bold; recall on the many-to-one subset; F1 per frame-size bin of each F2S group),
`results.json` (every number, with the thresholds used), the F1 under each
convention for samples with nothing to find (`--empty`) and, for S2S,
`s2s_overlap.png` (accuracy and F1 over 10 overlap-ratio bins) with the same
curve as tables under each convention.
"""

from __future__ import annotations

import argparse
import sys

from sga.allocators.tuning import TUNE_TRIALS
from sga.data.errors import DataError
from sga.data.scene_graph import MODALITIES
from sga.metrics.matching import DEFAULT_EMPTY, EMPTY
from sga.pipelines.matching_eval import BASELINES, PROTOCOLS, run_evaluation


def main(argv: list[str] | None = None) -> dict:
    """Evaluate checkpoints and baselines; write results.md/json into --out."""
    p = argparse.ArgumentParser(prog="python -m sga.evaluate", description=__doc__)
    p.add_argument("--ckpt", action="append", default=[], help="checkpoint (repeat)")
    p.add_argument(
        "--name",
        action="append",
        default=[],
        help="a method name per --ckpt, in order (default: its run folder)",
    )
    p.add_argument(
        "--data-root",
        default=None,
        help="dataset root (default: the synthetic default set)",
    )
    p.add_argument(
        "--synth-preset",
        default="default",
        help="the synthetic set to generate without --data-root (default, paper)",
    )
    p.add_argument("--task", default="f2s", choices=["f2s", "s2s", "all"])
    p.add_argument("--baselines", nargs="*", default=list(BASELINES))
    p.add_argument("--allocators", nargs="*", default=["mnn", "mcf"])
    p.add_argument(
        "--protocol",
        default="paper",
        choices=list(PROTOCOLS),
        help="paper: our models keep their allocator values (the appendix's),"
        " the baselines' thresholds are tuned; tuned: ours are tuned too",
    )
    p.add_argument(
        "--tune-trials",
        type=int,
        default=TUNE_TRIALS,
        help="Optuna trials per tuned parameter set on validation (0: defaults)",
    )
    p.add_argument(
        "--max-pairs",
        type=int,
        default=None,
        help="evaluate only the first N pairs of each group",
    )
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument(
        "--split",
        default="test",
        choices=["test", "validation"],
        help="groups to report (thresholds are always tuned on validation)",
    )
    p.add_argument(
        "--without",
        nargs="*",
        default=[],
        choices=list(MODALITIES),
        help="remove these features from both graphs of every pair (vl, text);"
        " baselines that read them are left out",
    )
    p.add_argument(
        "--empty",
        default=DEFAULT_EMPTY,
        choices=list(EMPTY),
        help="samples with nothing to find and nothing predicted: skip (left out"
        " of P/R/F1, kept in accuracy; the paper's reading), one (P = R = F1 = 1)"
        " or zero; the F1 under every convention is reported beside",
    )
    p.add_argument("--out", default="runs/eval")
    args = p.parse_args(argv)
    if args.name and len(args.name) != len(args.ckpt):
        p.error(f"{len(args.name)} --name for {len(args.ckpt)} --ckpt")
    command = "python -m sga.evaluate " + " ".join(
        argv if argv is not None else sys.argv[1:]
    )
    try:
        summary, md = run_evaluation(
            args.ckpt,
            out=args.out,
            data_root=args.data_root,
            synth_preset=args.synth_preset,
            task=args.task,
            baselines=args.baselines,
            allocators=args.allocators,
            tune_trials=args.tune_trials,
            max_pairs=args.max_pairs,
            batch_size=args.batch_size,
            split=args.split,
            command=command,
            without=args.without,
            protocol=args.protocol,
            empty=args.empty,
            names=args.name,
        )
    except DataError as e:
        print(f"sga.evaluate: error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    print(md)
    return summary


if __name__ == "__main__":
    main()
