"""Training throughput: the demo model, the paper's L and H models; this code and a
baseline commit side by side in one run.

One optimiser step = encoder on both graphs + matcher + loss + backward + gradient
clipping + AdamW, as ``AlignmentModule.training_step`` does (the demo model with
its modality dropout), on batches of the default synthetic F2S set from each
code's own training loader. Each (code, model, threads) runs in its own
subprocess; the baseline's ``src/`` is taken from git (``git archive``) into a
temporary folder and put first on its ``PYTHONPATH``, so both codes run the same
script on the same machine in the same run. Each worker also reports the loss
and gradient norm of one fixed batch in eval mode (no dropout) from a seed-0
initialisation: equal within float tolerance when the change is a pure speed-up.

``--precisions fp32 bf16`` measures each code in both: bf16 is autocast over fp32
weights (Lightning's ``--trainer.precision=bf16-mixed``, on CPUs with
AVX512-BF16 / AMX as on CUDA); every speed-up is against the first code in fp32.
bf16 changes the arithmetic, so its fixed-batch loss is compared with fp32's
only to show the rounding it costs.

``--compile`` adds this tree under ``torch.compile(model, dynamic=True)`` beside
it in eager mode (its warm-up steps, the compilations, are reported apart).

``--roofline`` profiles this tree's step instead (``torch.profiler`` with
FLOP counts, one thread): the share of the step's kernel time in matrix
products and attention, the matrix products' GFLOP/s against a large sgemm's
on the same core, and the fp32 speed-up that removing everything else would
leave at most.

Run: `python bench/bench_training.py [--baseline REF] [--models demo H]
[--threads 1 2] [--steps 6] [--device cuda] [--precisions fp32 bf16] [--compile]
[--roofline]`
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path


def pair_count(batch) -> int:  # noqa: ANN001 (either code's batch)
    """Pairs in a batch; written here because a baseline's sga may predate
    :func:`sga.data.pair.pair_count` (the same count)."""
    if "pos0_ptr" in batch:
        return int(batch["pos0_ptr"].numel()) - 1
    return int(batch.num_graphs)


ROOT = Path(__file__).resolve().parent.parent
PAPER_EPOCH = 557_000
MODELS = ("demo", "L", "H")


def build(kind: str):  # noqa: ANN201 (returns the model, its loss and dropout)
    """The demo model (configs/demo.yaml), or the paper's L / H model, its loss and
    the modality dropout of its config."""
    from sga.losses import AssignmentNLLLoss, InfoNCELoss
    from sga.models import CosineMatcher, DGSAEncoder, LightGlue3D

    try:
        from sga.models.pair_model import PairModel
    except ImportError:  # a baseline from before the module's rename
        from sga.models.pair import PairModel

    if kind == "demo":
        enc = DGSAEncoder(
            heads=8, layers=2, dropout=0.1, width=128, out_dim=128, learn_missing=True
        )
        mat = LightGlue3D(128, layers=3, heads=4, zero_shot_prior=True)
        return PairModel(enc, mat), AssignmentNLLLoss(), {"vl": 0.3, "text": 0.1}
    enc = DGSAEncoder(width=512, out_dim=512, heads=8, layers=4)
    if kind == "L":
        loss = InfoNCELoss(assignment_weight=0.1)
        return PairModel(enc, CosineMatcher(512)), loss, {}
    return PairModel(enc, LightGlue3D(512, layers=9, heads=4)), AssignmentNLLLoss(), {}


BATCH = {"demo": 32, "L": 64, "H": 64}  # the configs' batch sizes
WARM_STEPS = 2  # steps before the clock starts
WARM_STEPS_COMPILED = 4  # torch.compile: the first shapes' compilations


def training_batches(batch_size: int, n: int) -> tuple:
    """The default synthetic set's data module and its first `n` training
    batches (seed 0)."""
    import torch

    from sga.data.datamodule import ScanNetSGDataModule

    dm = ScanNetSGDataModule(batch_size=batch_size, num_workers=0)
    dm.prepare_data()
    dm.setup("fit")
    torch.manual_seed(0)
    batches = []
    for b in dm.train_dataloader():
        batches.append(b)
        if len(batches) == n:
            break
    return dm, batches


def worker(
    kind: str,
    threads: int,
    steps: int,
    device: str,
    batch_size: int,
    amp: bool,
    compiled: bool = False,
) -> dict:
    """Measure one model with the `sga` on the path; returns the result row."""
    import torch

    from sga.data.pair import collate, drop_modalities

    torch.set_num_threads(threads)
    dev = torch.device(device)
    warm = WARM_STEPS_COMPILED if compiled else WARM_STEPS
    dm, batches = training_batches(batch_size, steps + warm)
    ds = dm.train_dataloader().dataset
    fixed = collate([ds[i] for i in range(batch_size)])  # the same in every code
    torch.manual_seed(0)
    model, loss_fn, dropout = build(kind)
    model.to(dev)
    loss_fn.to(dev)

    # the loss and gradient norm of a fixed batch, no dropout, seed-0 weights
    model.eval()
    with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=amp):
        out, d = model(fixed.to(dev))
        total = loss_fn(out, d["matches0"], d["mask0"], d["mask1"])["total"]
    fixed_loss = total.float().mean()
    fixed_loss.backward()
    grads = [p.grad.double() for p in model.parameters() if p.grad is not None]
    grad = torch.sqrt(sum((g**2).sum() for g in grads))
    model.zero_grad(set_to_none=True)
    model.train()
    params = list(model.parameters()) + list(loss_fn.parameters())
    opt = torch.optim.AdamW(params, lr=2e-4, weight_decay=0.01)
    forward = torch.compile(model, dynamic=True) if compiled else model

    def step(b) -> None:  # noqa: ANN001
        b = b.to(dev, non_blocking=True)
        if dropout:
            b = drop_modalities(b, dropout)
        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=amp):
            out, d = forward(b)
            loss = loss_fn(out, d["matches0"], d["mask0"], d["mask1"])["total"]
        opt.zero_grad(set_to_none=True)
        loss.float().mean().backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()

    t = time.perf_counter()
    for b in batches[:warm]:
        step(b)
    if dev.type == "cuda":
        torch.cuda.synchronize()
    warm_s = time.perf_counter() - t
    t = time.perf_counter()
    pairs = 0
    for b in batches[warm:]:
        step(b)
        pairs += pair_count(b)
    if dev.type == "cuda":
        torch.cuda.synchronize()
    rate = pairs / (time.perf_counter() - t)
    import sga

    return {
        "sga": str(Path(sga.__file__).resolve().parent.parent),
        "pairs/s": round(rate, 1),
        "warm-up s": round(warm_s, 1),
        "fixed-batch loss": float(fixed_loss),
        "fixed-batch grad norm": float(grad),
    }


GEMMS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::addbmm")


def roofline(kind: str, steps: int, batch_size: int) -> dict:
    """Where one thread's training step of `kind` spends its kernel time."""
    import torch
    from torch.profiler import profile

    from sga.data.pair import drop_modalities

    torch.set_num_threads(1)
    _, batches = training_batches(batch_size, steps + WARM_STEPS)
    torch.manual_seed(0)
    model, loss_fn, dropout = build(kind)
    params = list(model.parameters()) + list(loss_fn.parameters())
    opt = torch.optim.AdamW(params, lr=2e-4, weight_decay=0.01)

    def step(b) -> None:  # noqa: ANN001
        if dropout:
            b = drop_modalities(b, dropout)
        out, d = model(b)
        loss = loss_fn(out, d["matches0"], d["mask0"], d["mask1"])["total"]
        opt.zero_grad(set_to_none=True)
        loss.mean().backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()

    for b in batches[:WARM_STEPS]:
        step(b)
    with profile(with_flops=True) as prof:
        for b in batches[WARM_STEPS:]:
            step(b)
    ev = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in ev)
    gemm = [e for e in ev if e.key in GEMMS]
    gemm_s = sum(e.self_cpu_time_total for e in gemm) / 1e6
    attn = sum(e.self_cpu_time_total for e in ev if "scaled_dot_product" in e.key)
    a, c = torch.randn(2048, 2048), torch.randn(2048, 2048)
    a @ c
    t = time.perf_counter()
    for _ in range(5):
        a @ c
    peak = 5 * 2 * 2048**3 / (time.perf_counter() - t) / 1e9
    dense = (gemm_s * 1e6 + attn) / total
    return {
        "model": kind,
        "threads": 1,
        "matrix products (share of kernel time)": round(gemm_s * 1e6 / total, 3),
        "attention kernels (share)": round(attn / total, 3),
        "matrix products GFLOP/s": round(sum(e.flops for e in gemm) / gemm_s / 1e9, 1),
        "sgemm 2048^3 GFLOP/s": round(peak, 1),
        "fp32 speed-up left at most": round(1 / dense, 2),
    }


def baseline_tree(ref: str, into: Path) -> Path:
    """`src/` of commit `ref` extracted under `into`; returns that `src`."""
    blob = subprocess.run(
        ["git", "-C", str(ROOT), "archive", ref, "src"],
        check=True,
        capture_output=True,
    ).stdout
    tar = into / "src.tar"
    tar.write_bytes(blob)
    with tarfile.open(tar) as t:
        t.extractall(into, filter="data")
    return into / "src"


def run_worker(
    src: Path,
    kind: str,
    threads: int,
    args: argparse.Namespace,
    amp: bool,
    compiled: bool = False,
) -> dict:
    """One measurement in a subprocess with `src` first on the path."""
    env = {**os.environ, "PYTHONPATH": str(src)}
    cmd = [sys.executable, __file__, "--worker", kind, "--threads", str(threads)]
    cmd += ["--steps", str(args.steps), "--device", args.device]
    cmd += ["--amp"] if amp else []
    cmd += ["--compile"] if compiled else []
    cmd += ["--batch-size", str(args.batch_size or BATCH[kind])]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if res.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{res.stderr[-3000:]}")
    row = json.loads(res.stdout.strip().splitlines()[-1])
    if Path(row.pop("sga")) != src.resolve():  # the code measured is the one asked
        raise RuntimeError(f"the worker imported sga from elsewhere than {src}")
    return row


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--device", default="cpu")
    p.add_argument("--steps", type=int, default=6)
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    p.add_argument("--models", nargs="+", default=["demo", "H"], choices=MODELS)
    p.add_argument("--batch-size", type=int, default=None, help="default: config's")
    p.add_argument("--baseline", default=None, help="git ref to compare with")
    p.add_argument(
        "--precisions", nargs="+", default=["fp32"], choices=["fp32", "bf16"]
    )
    p.add_argument("--amp", action="store_true", help="= --precisions bf16")
    p.add_argument(
        "--compile",
        action="store_true",
        help="also torch.compile(dynamic=True) the model, eager beside it",
    )
    p.add_argument(
        "--roofline",
        action="store_true",
        help="profile this tree's step: the kernel time in matrix products",
    )
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.roofline:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from common import save

        rows = []
        for kind in args.models:
            rows.append(roofline(kind, args.steps, args.batch_size or BATCH[kind]))
            print(json.dumps(rows[-1]), flush=True)
        save("training_roofline", rows, "python " + " ".join(sys.argv))
        return
    if args.worker:
        row = worker(
            args.worker,
            args.threads[0],
            args.steps,
            args.device,
            args.batch_size,
            args.amp,
            args.compile,
        )
        print(json.dumps(row))
        return
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from common import save

    if args.amp:
        args.precisions = ["bf16"]

    head = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
        capture_output=True,
        text=True,
    ).stdout.strip()
    dirty = subprocess.run(
        ["git", "-C", str(ROOT), "status", "--porcelain", "src"],
        capture_output=True,
        text=True,
    ).stdout.strip()
    this = f"{head}{'+' if dirty else ''} (this tree"
    codes = [(f"{this})", ROOT / "src", False)]
    if args.compile:
        codes.append((f"{this}, torch.compile)", ROOT / "src", True))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        if args.baseline:
            src = baseline_tree(args.baseline, Path(tmp))
            codes.insert(0, (f"{args.baseline} (baseline)", src, False))
        for kind in args.models:
            for threads in args.threads:
                base = None  # the first code in the first precision
                for precision in args.precisions:
                    for code, src, compiled in codes:
                        amp = precision == "bf16"
                        r = run_worker(src, kind, threads, args, amp, compiled)
                        row = {
                            "model": kind,
                            "code": code,
                            "device": args.device + (" bf16" if amp else ""),
                            "threads": threads,
                            **r,
                            "557k-pair epoch (min)": round(
                                PAPER_EPOCH / r["pairs/s"] / 60, 1
                            ),
                        }
                        if base is None:
                            base = r
                        else:
                            row["speed-up"] = round(r["pairs/s"] / base["pairs/s"], 2)
                            row["loss diff"] = abs(
                                r["fixed-batch loss"] - base["fixed-batch loss"]
                            )
                        rows.append(row)
                        print(json.dumps(row), flush=True)
    topic = "training" if args.device == "cpu" else "training_gpu"
    topic += "_bf16" if "bf16" in args.precisions else ""
    topic += "_compile" if args.compile else ""
    if args.models != p.get_default("models"):  # another model set: its own file
        topic += "_" + "_".join(args.models)
    save(topic, rows, "python " + " ".join(sys.argv))


if __name__ == "__main__":
    main()
