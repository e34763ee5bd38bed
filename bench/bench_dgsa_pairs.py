"""DGSAConv's neighbour-to-neighbour attention: the two ways of scoring every
ordered pair of a centre's neighbours (K - 1 elementwise shifts of the padded
neighbour table, or one batched product per centre and head) side by side, by
the kNN k of the graph.

A demo-size batch: 32 F2S pairs, each a 10-node frame in a 3 x 3 x 2 m box and
a 60-node scan in an 8 x 6 x 2.5 m room, kNN edges within 3 m (the default
`max_dist`); one DGSAConv of width 128 with 8 heads (the demo's), forward +
backward, median of 9 runs on one and on two threads (the demo trains on two);
the largest difference of the two outputs is reported too.
`sga.nn.dgsa.ROLL_MAX_K` is where DGSAConv switches.

Run: ``python bench/bench_dgsa_pairs.py [--ks 4 6 8 16 24] [--threads 1 2]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import save  # noqa: E402
from sga.data.scene_graph import knn_edges  # noqa: E402
from sga.nn import dgsa  # noqa: E402


def batch(k: int, gen: torch.Generator, pairs: int = 32) -> tuple:
    """Positions `[N, 3]` and kNN edges of `pairs` frames and scans."""
    pos, edges, off = [], [], 0
    for _ in range(pairs):
        for n, extent in ((10, (3.0, 3.0, 2.0)), (60, (8.0, 6.0, 2.5))):
            p = torch.rand(n, 3, generator=gen) * torch.tensor(extent)
            edges.append(knn_edges(p.double(), k=k, max_dist=3.0) + off)
            pos.append(p)
            off += n
    return torch.cat(pos), torch.cat(edges, 1)


def fwd_bwd_ms(conv: dgsa.DGSAConv, x, pos, ei, repeats: int = 9) -> float:
    times = []
    for _ in range(repeats + 1):
        xx = x.clone().requires_grad_()
        t = time.perf_counter()
        conv(xx, pos, ei).square().mean().backward()
        times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times[1:])


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ks", type=int, nargs="+", default=[4, 6, 8, 16, 24])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    a = ap.parse_args(argv)
    rows = []
    for threads in a.threads:
        torch.set_num_threads(threads)
        rows += by_k(a.ks, threads)
    save(
        "dgsa_pairs",
        rows,
        "python bench/bench_dgsa_pairs.py --ks "
        + " ".join(map(str, a.ks))
        + " --threads "
        + " ".join(map(str, a.threads)),
    )


def by_k(ks: list[int], threads: int) -> list[dict]:
    gen = torch.Generator().manual_seed(0)
    rows = []
    for k in ks:
        pos, ei = batch(k, gen)
        torch.manual_seed(0)
        conv = dgsa.DGSAConv(128, heads=8, dropout=0.0)
        x = torch.randn(pos.shape[0], 128, generator=gen)
        table = dgsa.neighbour_table(ei, pos.shape[0])
        res, outs = {}, {}
        for path, limit in (("shifts", 10**6), ("matmul", 0)):
            dgsa.ROLL_MAX_K = limit
            conv.eval()
            with torch.no_grad():
                outs[path] = conv(x, pos, ei)
            conv.train()
            res[path] = fwd_bwd_ms(conv, x, pos, ei)
        dgsa.ROLL_MAX_K = ROLL_MAX_K
        rows.append(
            {
                "threads": threads,
                "kNN k": k,
                "K (largest in-degree)": table.k,
                "edges": ei.shape[1],
                "nodes": pos.shape[0],
                "shifts fwd+bwd ms": round(res["shifts"], 1),
                "matmul fwd+bwd ms": round(res["matmul"], 1),
                "shifts / matmul": round(res["shifts"] / res["matmul"], 2),
                "DGSAConv uses": "shifts" if table.k <= ROLL_MAX_K else "matmul",
                "max |difference|": float(
                    f"{(outs['shifts'] - outs['matmul']).abs().max():.1e}"
                ),
            }
        )
        print(rows[-1], flush=True)
    return rows


ROLL_MAX_K = dgsa.ROLL_MAX_K

if __name__ == "__main__":
    main()
