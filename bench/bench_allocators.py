"""Allocators and zero-shot baselines: fast MCF vs the networkx reference, MNN, ROMAN.

Run: `.venv/bin/python bench/bench_allocators.py` (one thread; synthetic scores shaped
like a matcher's dual-softmax output, F2S 5 vs 22 nodes and S2S 17 vs 17; the paper's
MCF parameters). Medians of repeated runs; fast and reference matches are checked to be
identical on every benchmarked problem.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import median_time, save  # noqa: E402
from sga.allocators import mcf, mcf_networkx, mcf_single, mnn  # noqa: E402
from sga.models.baselines import roman_baseline  # noqa: E402


def problems(
    rng: np.random.Generator, b: int, m: int, n: int, shared: float = 0.1
) -> tuple[np.ndarray, ...]:
    """Scores `[b, m+1, n+1]` (dustbin), positions, VLM-like features of graph 0/1.

    Each query node has a true map node (a fraction `shared` of them share one:
    many-to-one); scores are a LightGlue-style dual softmax of noisy logits.
    """
    p = np.zeros((b, m + 1, n + 1))
    pos0, pos1 = np.zeros((b, m, 3)), np.zeros((b, n, 3))
    f0, f1 = np.zeros((b, m, 64)), np.zeros((b, n, 64))
    for s in range(b):
        pos1[s] = rng.uniform(0, 6, (n, 3))
        gt = rng.choice(n, m, replace=False)
        dup = rng.random(m) < shared
        gt[dup] = gt[0]
        pos0[s] = pos1[s, gt] + rng.normal(0, 0.05, (m, 3))
        logits = rng.normal(0, 1.5, (m + 1, n + 1))
        logits[np.arange(m), gt] += 5.0
        a = np.exp(logits - logits.max(1, keepdims=True))
        c = np.exp(logits - logits.max(0, keepdims=True))
        p[s] = np.sqrt(a / a.sum(1, keepdims=True) * c / c.sum(0, keepdims=True))
        labels = rng.integers(0, 6, n)  # few labels: ambiguous same-label nodes
        proto = rng.normal(size=(6, 64))
        f1[s] = proto[labels] + 0.3 * rng.normal(size=(n, 64))
        f0[s] = proto[labels[gt]] + 0.3 * rng.normal(size=(m, 64))
    return p, pos0, pos1, f0, f1


COLUMNS = (
    "networkx ms/sample",
    "fast ms/sample (1 call each)",
    "speed-up (1 call each)",
    "fast ms/batch of 64",
    "speed-up (batch of 64)",
    "networkx ms/batch of 64",
)


def row(case: str, *values: str) -> dict[str, str]:
    """A result row; missing trailing values are blank."""
    vals = list(values) + [""] * (len(COLUMNS) - len(values))
    return {"case": case, **dict(zip(COLUMNS, vals, strict=True))}


def ms(t: float) -> str:
    """Seconds as milliseconds text."""
    return f"{1e3 * t:.3f}"


def bench_mcf(p, pos0, pos1, m: int, n: int, cap: int | None, kw: dict) -> list[str]:
    """Reference per sample, fast per sample (one call each) and fast per batch."""
    b = p.shape[0]
    args = [(p[s, :m, :n], pos0[s], pos1[s]) for s in range(b)]
    ref = [mcf_networkx(*a, cap_max=cap, **kw) for a in args]
    fast = [mcf_single(*a, cap_max=cap, **kw) for a in args]
    assert all(np.array_equal(x, y) for x, y in zip(fast, ref, strict=True))
    ts, t0, t1 = (torch.from_numpy(x) for x in (p, pos0, pos1))
    batched = mcf(ts, t0, t1, cap_max=cap, **kw)
    assert all(batched[s].tolist() == ref[s].tolist() for s in range(b))
    t_ref = median_time(lambda: [mcf_networkx(*a, cap_max=cap, **kw) for a in args], 5)
    t_one = median_time(lambda: [mcf_single(*a, cap_max=cap, **kw) for a in args], 7)
    t_batch = median_time(lambda: mcf(ts, t0, t1, cap_max=cap, **kw), repeats=15)
    t_ref, t_one = t_ref / b, t_one / b
    return [
        ms(t_ref),
        ms(t_one),
        f"{t_ref / t_one:.0f}x",
        ms(t_batch),
        f"{b * t_ref / t_batch:.0f}x",
        f"{b * 1e3 * t_ref:.1f}",
    ]


def main() -> None:
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    rows: list[dict] = []
    kw = dict(tau=0.3, k=5, c_unmatched=2.0, lam=1.0, max_iter=5)
    for task, m, n in (("F2S", 5, 22), ("S2S", 17, 17)):
        p, pos0, pos1, f0, f1 = problems(rng, 64, m, n)
        for cap in (None, 1):
            vals = bench_mcf(p, pos0, pos1, m, n, cap, kw)
            rows.append(row(f"MCF {task} {m}x{n} cap={cap}", *vals))
        ts = torch.from_numpy(p).float()
        one = median_time(lambda ts=ts: mnn(ts[:1], 0.2), repeats=25)
        full = median_time(lambda ts=ts: mnn(ts, 0.2), repeats=25)
        rows.append(row(f"MNN {task} {m}x{n}", "", ms(one), "", ms(full)))
        g0, g1 = torch.from_numpy(f0).float(), torch.from_numpy(f1).float()
        q0, q1 = torch.from_numpy(pos0).float(), torch.from_numpy(pos1).float()

        def roman(b: int, g0=g0, g1=g1, q0=q0, q1=q1) -> None:
            roman_baseline(g0[:b], g1[:b], q0[:b], q1[:b], sim_threshold=0.5, eps=0.3)

        one = median_time(lambda: roman(1), repeats=25)
        full = median_time(lambda: roman(64), repeats=9)
        rows.append(row(f"ROMAN baseline {task} {m}x{n}", "", ms(one), "", ms(full)))
    save("allocators", rows, command=".venv/bin/python bench/bench_allocators.py")


if __name__ == "__main__":
    main()
