"""Values the paper states in its text (``shared/paper/opensga.tex``), read from
the text itself, so that tests compare sga's defaults with the paper and not
with sga's own constants."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

PAPER = Path(__file__).resolve().parents[1].parent / "shared" / "paper" / "opensga.tex"


def _tex() -> str:
    if not PAPER.exists():
        pytest.skip(f"the paper is not available: {PAPER} is missing")
    return " ".join(PAPER.read_text().split())


def _find(pattern: str) -> re.Match:
    m = re.search(pattern, _tex())
    assert m, f"the paper no longer says {pattern!r}"
    return m


def mcf_parameters() -> dict[str, float]:
    """The appendix: "the key parameters are tau=0.3, K=5, C_unmatched=2.0,
    lambda=1.0, and a maximum of 5 iterations"."""
    m = _find(
        r"\$\\tau=([\d.]+)\$, \$K=(\d+)\$, \$\\text\{C\}_\{unmatched\}=([\d.]+)\$, "
        r"\$\\lambda=([\d.]+)\$, and a maximum of (\d+) iterations"
    )
    tau, k, c, lam, it = m.groups()
    return {"tau": float(tau), "k": int(k), "c_unmatched": float(c),
            "lam": float(lam), "max_iter": int(it)}  # fmt: skip


def mnn_thresholds() -> dict[str, float]:
    """The appendix: MNN's minimum similarity for H and for L."""
    m = _find(
        r"set to ([\d.]+) for the LightGlue3D \(H\) version and ([\d.]+) for the "
        r"efficient matcher \(L\) version"
    )
    return {"H": float(m.group(1)), "L": float(m.group(2))}


def training() -> dict[str, float]:
    """Sec. 5: epochs, optimizer, learning rate, batch size; the appendix: the
    DGSA encoder's heads, layers, dropout and the fused width."""
    m = _find(
        r"trained for (\d+) epochs using the (\w+) optimizer.*?learning rate of "
        r"\$(\d+)\\times10\^\{(-\d+)\}\$ and a batch size of (\d+)"
    )
    epochs, opt, mant, exp, batch = m.groups()
    e = _find(
        r"DGSA encoder uses (\d+) attention heads, (\d+) layers, and a dropout rate "
        r"of ([\d.]+)\. The fused feature dimension for both LightGlue3D and the "
        r"efficient matcher is (\d+)"
    )
    heads, layers, dropout, width = e.groups()
    return {"epochs": int(epochs), "optimizer": opt,
            "lr": float(mant) * 10.0 ** int(exp), "batch_size": int(batch),
            "heads": int(heads), "layers": int(layers), "dropout": float(dropout),
            "width": int(width)}  # fmt: skip
