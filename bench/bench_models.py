"""Benchmark the neural modules on CPU at frame-to-scan sizes (one thread).

For every encoder (DGSA, T-GNN at width 64 and 512, FFN) and matcher (cosine,
LightGlue3D 512 / 9 layers, and kornia's 2D LightGlue at the same width and depth
when kornia is installed) it measures

- forward + backward of a batch of 64 pairs (5 frame nodes vs 22 map nodes, k=4 kNN
  edges), as ms per batch and pairs/s (training mode, the training loss);
- forward ms per pair at batch 1 (eval, inference mode), and for matchers also at
  batch 64; LightGlue3D and kornia's LightGlue also with bf16 weights (inference).

Medians over repeats of both wall-clock and process CPU time are reported (the CPU
time is the steadier one on a shared machine). Prints a Markdown table and writes
`bench/results/models.json`.

Usage: python bench/bench_models.py [--repeats 5] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine  # noqa: E402
from sga.data import knn_edges
from sga.losses import AssignmentNLLLoss, InfoNCELoss
from sga.models import (
    CosineMatcher,
    DGSAEncoder,
    FFNEncoder,
    LightGlue3D,
    TGNNEncoder,
)

M_NODES, N_NODES, K_NN, DIM = 5, 22, 4, 512
RESULTS = Path(__file__).resolve().parent / "results" / "models.json"


def timeit(fn: Callable[[], object], repeats: int, warmup: int = 1) -> dict:
    """Median wall and CPU milliseconds of `fn()` over `repeats` runs."""
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(1e3 * (time.perf_counter() - t0))
        cpu.append(1e3 * (time.process_time() - c0))
    return {"wall_ms": statistics.median(wall), "cpu_ms": statistics.median(cpu)}


def graphs(b: int, gen: torch.Generator) -> dict:
    """A flat batch of `b` F2S pairs: node features, positions and kNN edges."""
    out: dict = {}
    for side, n, extent in ((0, M_NODES, 3.0), (1, N_NODES, 8.0)):
        pos = [torch.rand(n, 3, generator=gen) * extent for _ in range(b)]
        ei = [knn_edges(p, K_NN, None) + i * n for i, p in enumerate(pos)]
        out[f"pos{side}"] = torch.cat(pos)
        out[f"edge_index{side}"] = torch.cat(ei, dim=1)
        out[f"vl{side}"] = torch.randn(b * n, 256, generator=gen)
        out[f"text{side}"] = torch.randn(b * n, 384, generator=gen)
        out[f"size{side}"] = torch.rand(b * n, 3, generator=gen)
    # frame node i matches map node i (the last frame node is unmatched)
    m0 = torch.arange(M_NODES).repeat(b, 1)
    m0[:, -1] = -1
    out["matches0"] = m0
    out["b"] = b
    return out


def flat(data: dict) -> dict:
    """Both sides concatenated: one encoder call per batch."""
    off = data["pos0"].shape[0]
    return {
        "pos": torch.cat([data["pos0"], data["pos1"]]),
        "edge_index": torch.cat([data["edge_index0"], data["edge_index1"] + off], 1),
        "vl": torch.cat([data["vl0"], data["vl1"]]),
        "text": torch.cat([data["text0"], data["text1"]]),
        "size": torch.cat([data["size0"], data["size1"]]),
    }


def bench_training(
    module: torch.nn.Module, step: Callable[[], None], b: int, repeats: int
) -> dict:
    """Forward + backward ms of one training `step` over `b` pairs, and pairs/s."""
    module.train()
    fb = timeit(step, repeats)
    return {
        "fwd_bwd_wall_ms": fb["wall_ms"],
        "fwd_bwd_cpu_ms": fb["cpu_ms"],
        "pairs_per_s_wall": 1e3 * b / fb["wall_ms"],
        "pairs_per_s_cpu": 1e3 * b / fb["cpu_ms"],
    }


def bench_encoder(enc: torch.nn.Module, big: dict, one: dict, repeats: int) -> dict:
    x_big, x_one = flat(big), flat(one)

    def train_step() -> None:
        enc.zero_grad(set_to_none=True)
        enc(**x_big).square().mean().backward()

    res = bench_training(enc, train_step, big["b"], repeats)
    enc.eval()
    with torch.inference_mode():
        f1 = timeit(lambda: enc(**x_one), 10 * repeats, warmup=3)
    return {
        **res,
        "fwd_b1_wall_ms_per_pair": f1["wall_ms"],
        "fwd_b1_cpu_ms_per_pair": f1["cpu_ms"],
    }


def matcher_inputs(b: int, gen: torch.Generator, grad: bool) -> dict:
    return {
        "desc0": torch.randn(b, M_NODES, DIM, generator=gen).requires_grad_(grad),
        "desc1": torch.randn(b, N_NODES, DIM, generator=gen).requires_grad_(grad),
        "pos0": torch.rand(b, M_NODES, 3, generator=gen) * 3,
        "pos1": torch.rand(b, N_NODES, 3, generator=gen) * 8,
        "mask0": torch.ones(b, M_NODES, dtype=torch.bool),
        "mask1": torch.ones(b, N_NODES, dtype=torch.bool),
    }


def bench_matcher(
    matcher: torch.nn.Module,
    loss: torch.nn.Module,
    big: dict,
    repeats: int,
    gen: torch.Generator,
) -> dict:
    x_big = matcher_inputs(big["b"], gen, grad=True)
    m0 = big["matches0"]

    def train_step() -> None:
        matcher.zero_grad(set_to_none=True)
        out = matcher(**x_big)
        loss(out, m0, x_big["mask0"], x_big["mask1"])["total"].mean().backward()

    return {
        **bench_training(matcher, train_step, big["b"], repeats),
        **bench_inference(matcher, big["b"], repeats, gen),
    }


def bench_inference(
    matcher: torch.nn.Module, b: int, repeats: int, gen: torch.Generator
) -> dict:
    """Forward ms per pair at batch 1 and at batch `b` (eval, inference mode)."""
    x_b64 = matcher_inputs(b, gen, grad=False)
    x_one = matcher_inputs(1, gen, grad=False)
    matcher.eval()
    with torch.inference_mode():
        f64 = timeit(lambda: matcher(**x_b64), repeats)
        f1 = timeit(lambda: matcher(**x_one), 10 * repeats, warmup=3)
    return {
        "fwd_b1_wall_ms_per_pair": f1["wall_ms"],
        "fwd_b1_cpu_ms_per_pair": f1["cpu_ms"],
        "fwd_batch_wall_ms_per_pair": f64["wall_ms"] / b,
        "fwd_batch_cpu_ms_per_pair": f64["cpu_ms"] / b,
    }


def bench_kornia(
    b: int,
    repeats: int,
    gen: torch.Generator,
    dtype: torch.dtype = torch.float32,
    dim: int = DIM,
    layers: int = 9,
    heads: int = 4,
) -> dict | None:
    """kornia's LightGlue (2D), width `dim`, `layers` layers, every layer run,
    forward only (weights and descriptors in `dtype`)."""
    try:
        from kornia.feature import LightGlue
    except ImportError:
        return None
    model = LightGlue(
        features=None,
        input_dim=dim,
        descriptor_dim=dim,
        n_layers=layers,
        num_heads=heads,
        depth_confidence=-1,
        width_confidence=-1,
        flash=False,
    ).eval()
    model.to(dtype)

    def data(bb: int) -> dict:
        def side(n: int) -> dict:
            return {
                "keypoints": (
                    torch.rand(bb, n, 2, generator=gen) * torch.tensor([640.0, 480.0])
                ).to(dtype),
                "descriptors": torch.randn(bb, n, dim, generator=gen).to(dtype),
                "image_size": torch.tensor([[640.0, 480.0]]).repeat(bb, 1),
            }

        return {"image0": side(M_NODES), "image1": side(N_NODES)}

    d1, d64 = data(1), data(b)
    with torch.inference_mode():
        f64 = timeit(lambda: model(d64), repeats)
        f1 = timeit(lambda: model(d1), 10 * repeats, warmup=3)
    import kornia

    return {
        "version": kornia.__version__,
        "fwd_b1_wall_ms_per_pair": f1["wall_ms"],
        "fwd_b1_cpu_ms_per_pair": f1["cpu_ms"],
        "fwd_batch_wall_ms_per_pair": f64["wall_ms"] / b,
        "fwd_batch_cpu_ms_per_pair": f64["cpu_ms"] / b,
    }


def bench_gemm(repeats: int) -> list[dict]:
    """GFLOP/s of `x @ W` over 48 distinct 1024x1024 weights (~ LightGlue3D's 47 M
    parameters, so they stream from memory as in a forward pass) for the 27 token
    rows of one F2S pair and the 1,728 of a batch of 64, fp32 and bf16."""
    out = []
    for dtype in (torch.float32, torch.bfloat16):
        weights = [torch.randn(1024, 1024).to(dtype) for _ in range(48)]
        for rows in (M_NODES + N_NODES, 64 * (M_NODES + N_NODES)):
            x = torch.randn(rows, 1024).to(dtype)
            t = timeit(lambda x=x, ws=weights: [x @ w for w in ws], repeats)
            flop = 2.0 * rows * 1024 * 1024 * len(weights)
            out.append(
                {
                    "model": f"GEMM [{rows}, 1024] @ 48 x [1024, 1024]",
                    "kind": f"gemm {str(dtype).removeprefix('torch.')}",
                    "gflop_per_s": flop / (1e6 * t["cpu_ms"]),
                }
            )
    return out


def fmt(v: float | None, digits: int = 1) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--quick", action="store_true", help="2 repeats, batch 16")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    if args.quick:
        args.repeats, args.batch = 2, 16
    torch.set_num_threads(1)
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    big, one = graphs(args.batch, gen), graphs(1, gen)
    load0 = os.getloadavg()

    rows: list[dict] = []
    encoders = [
        ("DGSAEncoder", 512, 4, lambda: DGSAEncoder()),
        ("TGNNEncoder", 64, 4, lambda: TGNNEncoder(width=64, out_dim=64)),
        ("TGNNEncoder", 512, 4, lambda: TGNNEncoder()),
        ("FFNEncoder", 512, 2, lambda: FFNEncoder()),
    ]
    for name, width, layers, build in encoders:
        res = bench_encoder(build(), big, one, args.repeats)
        rows.append(
            {"model": name, "kind": "encoder", "width": width, "layers": layers, **res}
        )
        print(f"done {name} {width}", file=sys.stderr)
    matchers = [
        ("CosineMatcher", DIM, 0, CosineMatcher(DIM), InfoNCELoss()),
        ("LightGlue3D", DIM, 9, LightGlue3D(DIM, layers=9), AssignmentNLLLoss()),
    ]
    for name, width, layers, matcher, loss in matchers:
        res = bench_matcher(matcher, loss, big, args.repeats, gen)
        rows.append(
            {"model": name, "kind": "matcher", "width": width, "layers": layers, **res}
        )
        print(f"done {name}", file=sys.stderr)
    # bf16 inference (the same weights cast; descriptors cast on entry)
    lg_bf16 = matchers[1][3].to(torch.bfloat16)
    res = bench_inference(lg_bf16, args.batch, args.repeats, gen)
    rows.append(
        {"model": "LightGlue3D bf16", "kind": "matcher", "width": DIM, "layers": 9}
        | res
    )
    kornia_rows = [
        ("kornia LightGlue (2D)", bench_kornia(args.batch, args.repeats, gen)),
        (
            "kornia LightGlue (2D) bf16",
            bench_kornia(args.batch, args.repeats, gen, torch.bfloat16),
        ),
    ]
    kornia_res = kornia_rows[0][1]
    for name, res in kornia_rows:
        if res is not None:
            rows.append(
                {"model": name, "kind": "matcher", "width": DIM, "layers": 9} | res
            )

    gemm = bench_gemm(args.repeats)
    b = args.batch
    print(
        f"\n### Models on CPU, 1 thread: {b} pairs of {M_NODES} vs {N_NODES} nodes, "
        f"k={K_NN} kNN (median of {args.repeats}; wall / CPU ms)\n"
    )
    print(
        f"| model | width | layers | fwd+bwd b{b} ms | pairs/s | "
        f"fwd b1 ms/pair | fwd b{b} ms/pair |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        fb = (
            f"{fmt(r.get('fwd_bwd_wall_ms'), 0)} / {fmt(r.get('fwd_bwd_cpu_ms'), 0)}"
            if "fwd_bwd_wall_ms" in r
            else "–"
        )
        pps = (
            f"{fmt(r['pairs_per_s_wall'], 0)} / {fmt(r['pairs_per_s_cpu'], 0)}"
            if "pairs_per_s_wall" in r
            else "–"
        )
        f1 = (
            f"{fmt(r['fwd_b1_wall_ms_per_pair'], 2)} / "
            f"{fmt(r['fwd_b1_cpu_ms_per_pair'], 2)}"
        )
        f64 = (
            f"{fmt(r['fwd_batch_wall_ms_per_pair'], 2)} / "
            f"{fmt(r['fwd_batch_cpu_ms_per_pair'], 2)}"
            if "fwd_batch_wall_ms_per_pair" in r
            else "–"
        )
        print(
            f"| {r['model']} | {r['width']} | {r['layers']} | {fb} | {pps} | "
            f"{f1} | {f64} |"
        )
    if kornia_res is None:
        print("\nkornia: not installed (pip install kornia to compare its LightGlue)")
    print("\n| GEMM | dtype | GFLOP/s |\n|---|---|---|")
    for r in gemm:
        print(f"| {r['model']} | {r['kind']} | {r['gflop_per_s']:.0f} |")
    rows += gemm

    report = {
        "topic": "models",
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "machine": {
            **machine(),
            "platform": platform.platform(),
            "loadavg_start": load0,
            "loadavg_end": os.getloadavg(),
        },
        "config": {
            "batch": b,
            "nodes0": M_NODES,
            "nodes1": N_NODES,
            "knn": K_NN,
            "repeats": args.repeats,
            "statistic": "median",
        },
        "kornia": "installed" if kornia_res is not None else "not installed",
        "results": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
