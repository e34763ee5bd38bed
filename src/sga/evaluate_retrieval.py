"""`python -m sga.evaluate_retrieval`: Tables 6 and 7 (CLS Recall@K, reranked
retrieval).

``python -m sga.evaluate_retrieval --align-ckpt A --retrieval-ckpt R --out DIR`` writes
``retrieval.md`` and ``retrieval.json``. The method (CLS filter, Top-K rerank by
node matching, direct or weighted) is :mod:`sga.pipelines.retrieval_eval`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sga.data.durable import atomic_write
from sga.data.errors import DataError
from sga.data.io import write_json
from sga.pipelines.retrieval_eval import run_retrieval
from sga.report.tables import retrieval_tables_markdown


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """`python -m sga.evaluate_retrieval`: Tables 6 and 7 for trained checkpoints."""
    ap = argparse.ArgumentParser(
        prog="python -m sga.evaluate_retrieval", description=__doc__
    )
    ap.add_argument("--align-ckpt", nargs="+", required=True, help="AlignmentModule")
    ap.add_argument(
        "--retrieval-ckpt",
        nargs="+",
        required=True,
        help="RetrievalModule checkpoints (one, or one per --align-ckpt)",
    )
    ap.add_argument("--names", nargs="+", help="a method name per --align-ckpt")
    ap.add_argument("--data-root", default=None, help="default: synthetic data")
    ap.add_argument("--synth-preset", default="default")
    ap.add_argument("--cache-dir", default=None)
    ap.add_argument("--split", default="test", choices=["validation", "test"])
    ap.add_argument(
        "--groups",
        nargs="+",
        default=["cross"],
        help="F2S groups to take queries from (default: cross, the cross-scan "
        "(medium) test set of the paper's Tables 6-7; all: every F2S group)",
    )
    ap.add_argument("--ks", nargs="+", type=int, default=[5, 10, 20])
    ap.add_argument("--allocator", default="mcf", choices=["mcf", "mnn"])
    ap.add_argument(
        "--level",
        default="room",
        choices=["room", "scan"],
        help="room: one database graph per room (its _00 scan), a frame is correct "
        "on its room; scan: every scan graph, correct only on the pair's own scan",
    )
    ap.add_argument("--max-queries", type=int, default=None)
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)

    r_ckpts = args.retrieval_ckpt
    if len(r_ckpts) == 1:
        r_ckpts = r_ckpts * len(args.align_ckpt)
    if len(r_ckpts) != len(args.align_ckpt):
        ap.error("give one --retrieval-ckpt or one per --align-ckpt")
    try:
        results = run_retrieval(
            args.align_ckpt,
            r_ckpts,
            names=args.names or [Path(p).stem for p in args.align_ckpt],
            data_root=args.data_root,
            synth_preset=args.synth_preset,
            cache_dir=args.cache_dir,
            split=args.split,
            groups=None if args.groups == ["all"] else args.groups,
            ks=args.ks,
            allocator=args.allocator,
            level=args.level,
            max_queries=args.max_queries,
            baseline=not args.no_baseline,
            device=args.device,
        )
    except DataError as e:
        print(f"sga.evaluate_retrieval: error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    md = retrieval_tables_markdown(results)
    with atomic_write(out / "retrieval.md", "w") as f:
        f.write(md)
    cmd = sys.argv[1:] if argv is None else list(argv)
    doc = {
        "command": "python -m sga.evaluate_retrieval " + " ".join(cmd),
        "results": results,
    }
    write_json(out / "retrieval.json", doc)
    print(md)
    print(f"wrote {out / 'retrieval.md'} and {out / 'retrieval.json'}")
    return results


if __name__ == "__main__":
    main()
