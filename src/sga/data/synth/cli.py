"""Synthetic ScanNet-SG (F2S self/cross/open-vocab, S2S), released or compact layout.

Usage::

    python -m sga.data.synth --out DIR --seed 0 [--preset default|paper|tiny]
        [--layout released|compact] [--workers N] [--scenes TRAIN VAL TEST]
        [--set key=value ...]

The command of :func:`sga.data.synth.generate.generate`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sga.data.synth.generate import generate
from sga.data.synth.label_features import table_strings
from sga.data.synth.presets import (
    LAYOUTS,
    PRESETS,
)
from sga.data.text import write_table


def _parse_value(v: str) -> object:
    try:
        return json.loads(v)
    except json.JSONDecodeError:
        return v


def main(argv: list[str] | None = None) -> None:
    """Command line entry point (see the module docstring)."""
    p = argparse.ArgumentParser(
        prog="python -m sga.data.synth", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--out", type=Path, help="dataset root to create")
    p.add_argument(
        "--text-table",
        action="store_true",
        help="write the label-embedding table of the presets' labels (TABLE_PRESETS"
        " x TABLE_SEEDS) for machines without SBERT, and exit",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--preset", default="default", choices=sorted(PRESETS))
    p.add_argument(
        "--layout",
        choices=LAYOUTS,
        help="released (pickles) or compact (native shards); default: the preset's",
    )
    p.add_argument("--workers", type=int, default=1)
    p.add_argument(
        "--scenes",
        type=int,
        nargs=3,
        metavar=("TRAIN", "VAL", "TEST"),
        help="number of scenes per split (overrides the preset)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a generator parameter (JSON value)",
    )
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    if a.text_table:
        print(write_table(table_strings()))
        return
    if a.out is None:
        p.error("--out is required")
    overrides: dict = {}
    if a.scenes:
        overrides.update(n_train=a.scenes[0], n_val=a.scenes[1], n_test=a.scenes[2])
    for kv in a.set:
        k, _, v = kv.partition("=")
        overrides[k] = _parse_value(v)
    try:
        root = generate(
            a.out,
            seed=a.seed,
            preset=a.preset,
            workers=a.workers,
            progress=not a.no_progress,
            overwrite=a.overwrite,
            layout=a.layout,
            **overrides,
        )
    except FileExistsError as e:
        p.exit(2, f"{p.prog}: error: {e}\n")
    print(root)
