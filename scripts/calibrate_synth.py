"""Zero-shot VLM CosSim F1 of a synthetic (or real) dataset against the paper's.

Usage: ``python scripts/calibrate_synth.py [DIR] [--generate] [--set key=value ...]
[--empty skip|one|zero]``. With ``--generate`` (or when DIR does not exist) the
default preset is generated into DIR first (with the overrides), so noise knobs can
be tried quickly. The threshold of each group is tuned for F1 on the validation
split (self -> self and open-vocab, cross -> cross, subscan -> subscan), then F1 is
reported on test; samples with nothing to find and nothing predicted are scored by
``--empty`` (:mod:`sga.metrics.matching`, default ``skip``, as ``sga.evaluate``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from sga.data.stats import PAPER, cosine_f1, find_pickles
from sga.metrics.matching import DEFAULT_EMPTY, EMPTY

THRESHOLDS = np.round(np.arange(0.60, 1.0, 0.0025), 4)
VAL_OF = {
    "self": "self",
    "cross": "cross",
    "subscan": "subscan",
    "open_vocab_self": "self",
    "open_vocab_cross": "cross",
}
PAPER_KEY = {
    "self": "self",
    "cross": "cross",
    "subscan": "subscan",
    "open_vocab_self": "open_vocab",
    "open_vocab_cross": "open_vocab",
}


def _load(files: list[Path]) -> list[dict]:
    from sga.data.io import load_scannet_sg_pickle

    return [s for f in files for s in load_scannet_sg_pickle(f)]


def calibrate(root: Path, empty: str = DEFAULT_EMPTY) -> dict:
    """Tuned threshold and test F1 per group (convention `empty`)."""
    files = find_pickles(root)
    thr = {}
    for g in ("self", "cross", "subscan"):
        if ("validation", g) in files:
            f1 = cosine_f1(_load(files["validation", g]), THRESHOLDS, empty)
            thr[g] = float(THRESHOLDS[int(np.argmax(f1))])
    out = {}
    for (split, g), fs in sorted(files.items()):
        if split != "test" or VAL_OF.get(g) not in thr:
            continue
        t = thr[VAL_OF[g]]
        out[g] = {
            "threshold": t,
            "f1": float(cosine_f1(_load(fs), [t], empty)[0]),
            "paper": PAPER["cossim_f1"][PAPER_KEY[g]],
        }
    ov = [g for g in ("open_vocab_self", "open_vocab_cross") if g in out]
    if ov:  # the paper reports one open-vocabulary number: pool both groups
        f1s, n = 0.0, 0
        for g in ov:
            k = len(_load(files["test", g]))
            f1s, n = f1s + out[g]["f1"] * k, n + k
        out["open_vocab"] = {
            "threshold": float("nan"),
            "f1": f1s / max(n, 1),
            "paper": PAPER["cossim_f1"]["open_vocab"],
        }
    return out


def main(argv: list[str] | None = None) -> None:
    """Command line entry point."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("root", type=Path, nargs="?", default=Path(".cache/calib"))
    p.add_argument("--generate", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--empty", default=DEFAULT_EMPTY, choices=list(EMPTY))
    a = p.parse_args(argv)
    if a.generate or not a.root.exists():
        from sga.data.synth import generate

        over = {}
        for kv in a.set:
            k, _, v = kv.partition("=")
            try:
                over[k] = json.loads(v)
            except json.JSONDecodeError:
                over[k] = v
        generate(a.root, seed=a.seed, overwrite=True, progress=False, **over)
    res = calibrate(a.root, a.empty)
    print(f"samples with nothing to find and nothing predicted: {a.empty}")
    print("| group | threshold (val) | CosSim F1 (test) | paper | diff |")
    print("|---|---:|---:|---:|---:|")
    for g, r in res.items():
        print(
            f"| {g} | {r['threshold']:.4f} | {r['f1']:.3f} | {r['paper']:.3f} | "
            f"{r['f1'] - r['paper']:+.3f} |"
        )
    json.dump(res, sys.stderr)
    print(file=sys.stderr)


if __name__ == "__main__":
    main()
