"""Training throughput of the L and H models (paper sizes: width 512, batch 64).

One optimiser step = encoder on both graphs + matcher + loss + backward + AdamW,
on real batches of the default synthetic F2S set straight from the cache loader.
Reports pairs/s, the projected time of a 557k-pair F2S epoch, and peak GPU memory
when run on CUDA.

Run: `python bench/bench_training.py [--device cuda] [--steps 10] [--threads 1]`
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import save  # noqa: E402
from sga.data.datamodule import ScanNetSGDataModule  # noqa: E402
from sga.lit import PairModel  # noqa: E402
from sga.losses import AssignmentNLLLoss, InfoNCELoss  # noqa: E402
from sga.models import CosineMatcher, DGSAEncoder, LightGlue3D  # noqa: E402

PAPER_EPOCH = 557_000


def build(kind: str) -> tuple[PairModel, torch.nn.Module]:
    """The paper's L (DGSA + cosine) or H (DGSA + LightGlue3D) model and its loss."""
    enc = DGSAEncoder(width=512, out_dim=512, heads=8, layers=4)
    if kind == "L":
        return PairModel(enc, CosineMatcher(512)), InfoNCELoss(assignment_weight=0.1)
    return PairModel(enc, LightGlue3D(512, layers=9, heads=4)), AssignmentNLLLoss()


def train_step(
    b,
    model: PairModel,
    loss_fn: torch.nn.Module,  # noqa: ANN001
    opt: torch.optim.Optimizer,
    dev: torch.device,
    amp: bool,
) -> None:
    """One optimiser step on batch `b`."""
    b = b.to(dev, non_blocking=True)
    with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=amp):
        out, d = model(b)
        loss = loss_fn(out, d["matches0"], d["mask0"], d["mask1"])["total"]
    opt.zero_grad(set_to_none=True)
    loss.float().mean().backward()
    opt.step()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--device", default="cpu")
    p.add_argument("--steps", type=int, default=6)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--amp", action="store_true", help="bf16 autocast (CUDA)")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    dev = torch.device(args.device)
    dm = ScanNetSGDataModule(batch_size=args.batch_size, num_workers=0)
    dm.prepare_data()
    dm.setup("fit")
    loader = dm.train_dataloader()
    batches = []
    for b in loader:
        batches.append(b)
        if len(batches) == args.steps + 2:
            break
    rows = []
    for kind in ("L", "H"):
        model, loss_fn = build(kind)
        model.to(dev).train()
        loss_fn.to(dev)
        opt = torch.optim.AdamW(
            list(model.parameters()) + list(loss_fn.parameters()), lr=2e-4
        )
        if dev.type == "cuda":
            torch.cuda.reset_peak_memory_stats()

        def step(b, model=model, loss_fn=loss_fn, opt=opt) -> None:  # noqa: ANN001
            train_step(b, model, loss_fn, opt, dev, args.amp)

        for b in batches[:2]:
            step(b)
        if dev.type == "cuda":
            torch.cuda.synchronize()
        t = time.perf_counter()
        pairs = 0
        for b in batches[2:]:
            step(b)
            pairs += b.num_graphs
        if dev.type == "cuda":
            torch.cuda.synchronize()
        dt = time.perf_counter() - t
        rate = pairs / dt
        row = {
            "model": f"{kind} (DGSA + {'cosine' if kind == 'L' else 'LightGlue3D'})",
            "device": args.device + (" bf16" if args.amp else ""),
            "threads": args.threads,
            "batch": args.batch_size,
            "pairs/s": round(rate, 1),
            "557k-pair epoch (min)": round(PAPER_EPOCH / rate / 60, 1),
        }
        if dev.type == "cuda":
            row["peak GPU memory (GiB)"] = round(
                torch.cuda.max_memory_allocated() / 2**30, 2
            )
        rows.append(row)
    topic = "training" if dev.type == "cpu" else "training_gpu"
    topic += "_bf16" if args.amp else ""
    save(topic, rows, "python " + " ".join(sys.argv))


if __name__ == "__main__":
    main()
