"""LightGlue3D's adaptive depth and point pruning on a trained checkpoint: F1 on the
test groups, layers run, nodes pruned and matcher time, beside kornia's LightGlue.

The encoder runs once per batch (the default synthetic set, F2S, batch 64, as
`sga.evaluate` batches it); the matcher then runs on the same inputs under each
setting.

1. On validation (self and cross: the default set has no open-vocabulary
   validation group): off, width (point pruning), and depth (early stopping) +
   width at each `--depth-confidence`; the depth confidence chosen is the one
   with the fewest layers whose F1 drops by at most 0.005 on every group.
2. On test: off, width, and depth and depth + width at every depth confidence
   (the chosen one marked), each with
   - F1 of MNN and of MCF with the checkpoint's own allocator values, per group
     (the `paper` protocol's F1 of `sga.evaluate`), and the worst drop;
   - the mean layers run and the share of real nodes pruned;
   - matcher ms per pair on those batches (their real, padded sizes);
   - matcher ms per pair at `bench_models.py`'s frame-to-scan size, 5 frame vs
     22 map nodes: real test pairs cut to that size (the frame's first 5 nodes,
     their true matches and other map nodes up to 22), at batch 1 and 64.
3. kornia's 2D LightGlue at the checkpoint's width, depth and heads with its own
   tricks off (`bench_models.bench_kornia`; its cost does not depend on the
   values), timed at the same size before and after ours; the faster of its two
   runs sets the ratios.

Usage: python bench/bench_adaptive.py [--ckpt CKPT] [--threads 1] [--max-pairs N]
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_models  # noqa: E402
from common import DEMO_CKPT, median_time, save  # noqa: E402
from sga.allocators import allocate
from sga.data.datamodule import ScanNetSGDataModule
from sga.data.pair import dense_batch
from sga.metrics import MatchingMetrics
from sga.pipelines.aligner import Aligner

DEPTH_CONFIDENCES = (0.95, 0.98, 0.99, 0.995)  # LightGlue's default first
TOLERANCE = 0.005  # the F1 change allowed on every group, MNN and MCF
CUT = (bench_models.M_NODES, bench_models.N_NODES)  # 5 frame vs 22 map nodes


def capture(model: torch.nn.Module, batch) -> tuple[tuple, dict, dict]:
    """The matcher's inputs `(args, kwargs)` for `batch`, and the dense batch."""
    seen: dict = {}

    def hook(_mod, args, kwargs):
        seen["args"], seen["kwargs"] = args, kwargs
        raise _Captured

    handle = model.matcher.register_forward_pre_hook(hook, with_kwargs=True)
    try:
        model(batch)
    except _Captured:
        pass
    finally:
        handle.remove()
    return seen["args"], seen["kwargs"], dense_batch(batch)


class _Captured(Exception):
    """Raised by the capture hook: the matcher itself is not run."""


def cut_pairs(inputs: list[tuple[tuple, dict, dict]], limit: int) -> list[dict]:
    """Pairs with at least 5 frame and 22 map nodes, cut to exactly that."""
    m, n = CUT
    out: list[dict] = []
    for args, kwargs, dense in inputs:
        d0, d1, p0, p1, mask0, mask1 = args
        for b in range(d0.shape[0]):
            r0 = mask0[b].nonzero().squeeze(1)
            r1 = mask1[b].nonzero().squeeze(1)
            if r0.numel() < m or r1.numel() < n:
                continue
            keep0 = r0[:m]
            truth = dense["matches0"][b, keep0]
            first = [int(j) for j in truth.tolist() if j >= 0]
            taken = set(first)
            rest = [j for j in r1.tolist() if j not in taken]
            keep1 = torch.tensor((first + rest)[:n])
            pair = {
                "desc0": d0[b, keep0][None],
                "desc1": d1[b, keep1][None],
                "pos0": p0[b, keep0][None],
                "pos1": p1[b, keep1][None],
            }
            if "prior" in kwargs:
                pair["prior"] = kwargs["prior"][b][keep0][:, keep1][None]
            out.append(pair)
            if len(out) == limit:
                return out
    return out


def stack(pairs: list[dict]) -> dict:
    return {k: torch.cat([p[k] for p in pairs]) for k in pairs[0]}


@contextlib.contextmanager
def threads(n: int) -> Iterator[None]:
    """torch on `n` threads inside the block."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def load_groups(model: torch.nn.Module, dm, split: str) -> dict[str, list]:
    """Captured matcher inputs of every batch of each group of `split`."""
    loaders = dm.test_dataloader() if split == "test" else dm.val_dataloader()
    with torch.inference_mode():
        return {
            name: [capture(model, batch) for batch in loader]
            for name, loader in zip(dm.group_names(split), loaders, strict=True)
        }


def evaluate(matcher, groups: dict[str, list], allocators: dict) -> dict:
    """F1 per group and allocator, mean layers run, share of real nodes pruned
    and matcher ms per pair over the batches of `groups`."""
    row: dict = {}
    layers, pruned, real, pairs, elapsed = [], 0, 0, 0, 0.0
    for name, inputs in groups.items():
        metrics = {a: MatchingMetrics() for a in ("mnn", "mcf")}
        for margs, kwargs, dense in inputs:
            with torch.inference_mode():
                t = time.perf_counter()
                out = matcher(*margs, **kwargs)
                elapsed += time.perf_counter() - t
            b = margs[0].shape[0]
            pairs += b
            layers += [out["stop_layer"]] * b
            real += int(margs[4].sum() + margs[5].sum())
            if "pruned0" in out:
                pruned += int(out["pruned0"].sum() + out["pruned1"].sum())
            s = out["log_assignment"].exp()
            for a, metric in metrics.items():
                pred = allocate(
                    a, s, dense["pos0"], dense["pos1"], dense["mask0"],
                    dense["mask1"], **allocators.get(a, {}),
                )  # fmt: skip
                metric.update(pred, dense["matches0"], dense["mask0"])
        for a, metric in metrics.items():
            row[f"{name} {a.upper()} F1"] = round(float(metric.compute()["f1"]), 4)
    row["layers run"] = round(statistics.mean(layers), 2)
    row["nodes pruned"] = round(pruned / max(real, 1), 3)
    row["batches ms/pair"] = round(1e3 * elapsed / max(pairs, 1), 3)
    return row


def worst_change(row: dict, ref: dict) -> float:
    """The largest F1 drop of `row` against `ref` over groups and allocators."""
    return max(ref[k] - row[k] for k in ref if k.endswith(" F1"))


def configure(matcher, depth: float | None, width: bool) -> None:
    """Adaptive depth at `depth` (None: off) and point pruning on or off."""
    matcher.adaptive_depth = depth is not None
    matcher.depth_confidence = matcher.depth_confidence if depth is None else depth
    matcher.point_pruning = width


def time_cut(matcher, cut: list[dict], batches: list[dict], args) -> dict:
    """Matcher ms per pair on the 5 vs 22 pairs, one at a time (the first
    `args.single`) and in `batches` of 64, on `args.threads` threads."""
    with threads(args.threads), torch.inference_mode():
        b1 = statistics.mean(
            1e3 * median_time(lambda p=p: matcher(**p), args.repeats)
            for p in cut[: args.single]
        )
        b64 = statistics.mean(
            1e3 * median_time(lambda x=x: matcher(**x), args.repeats) / 64
            for x in batches
        )
    return {"5 vs 22 B=1 ms/pair": round(b1, 3), "5 vs 22 B=64 ms/pair": round(b64, 3)}


def time_kornia(matcher, args: argparse.Namespace) -> dict | None:
    """kornia's LightGlue at the matcher's width, depth and heads, 5 vs 22 nodes,
    batch 1 and 64, `args.threads` (None without kornia)."""
    with threads(args.threads):
        return bench_models.bench_kornia(
            64,
            args.repeats,
            torch.Generator().manual_seed(0),
            dim=matcher.dim,
            layers=matcher.n_layers,
            heads=matcher.heads,
        )


def run(args: argparse.Namespace) -> list[dict]:
    torch.set_num_threads(args.eval_threads)
    aligner = Aligner.load(args.ckpt)
    model, allocators = aligner.model.eval(), aligner.allocators
    matcher = model.matcher
    dm = ScanNetSGDataModule(task="f2s", batch_size=64, max_eval_pairs=args.max_pairs)
    dm.prepare_data()
    dm.setup("fit")
    dm.setup("test")
    # 1. on validation: the most aggressive depth confidence that keeps F1
    val = load_groups(model, dm, "validation")
    configure(matcher, None, False)
    ref = evaluate(matcher, val, allocators)
    rows = [{"split": "validation", "setting": "off", **ref}]
    chosen, best_layers = None, float(matcher.n_layers)
    for dc in [None, *args.depth_confidence]:
        configure(matcher, dc, True)
        r = evaluate(matcher, val, allocators)
        drop = worst_change(r, ref)
        name = "width" if dc is None else f"depth {dc} + width"
        rows.append({"split": "validation", "setting": name, **r,
                     "worst F1 drop": round(drop, 4)})  # fmt: skip
        print(rows[-1], file=sys.stderr)
        if dc is not None and drop <= TOLERANCE and r["layers run"] < best_layers:
            chosen, best_layers = dc, r["layers run"]
    del val
    kornia_first = time_kornia(matcher, args)
    # 2. on test: off, width, and depth at every candidate (the chosen one marked)
    test = load_groups(model, dm, "test")
    cut = cut_pairs([x for g in test.values() for x in g], args.cut_pairs)
    print(f"{len(cut)} test pairs cut to {CUT[0]} vs {CUT[1]} nodes", file=sys.stderr)
    batches = [stack(cut[i : i + 64]) for i in range(0, len(cut) - 63, 64)]
    settings: list[tuple[str, float | None, bool]] = [
        ("off", None, False),
        ("width", None, True),
    ]
    for dc in args.depth_confidence:
        mark = " (chosen on validation)" if dc == chosen else ""
        settings += [(f"depth {dc}{mark}", dc, False), (f"depth {dc} + width{mark}",
                     dc, True)]  # fmt: skip
    test_ref = None
    for name, dc, width in settings:
        configure(matcher, dc, width)
        r = evaluate(matcher, test, allocators)
        test_ref = test_ref or r
        row = {"split": "test", "setting": name, **r}
        row["worst F1 drop"] = round(worst_change(r, test_ref), 4)
        if cut:
            row |= time_cut(matcher, cut, batches, args)
        rows.append(row)
        print(row, file=sys.stderr)
    configure(matcher, None, False)
    kornia = [kornia_first, time_kornia(matcher, args)]
    if kornia[0] is not None:
        # the faster of kornia's two runs (one before ours, one after) sets the ratios
        k1 = min(k["fwd_b1_wall_ms_per_pair"] for k in kornia)
        k64 = min(k["fwd_batch_wall_ms_per_pair"] for k in kornia)
        for row in rows:
            if "5 vs 22 B=1 ms/pair" in row:
                row["B=1 / kornia"] = round(row["5 vs 22 B=1 ms/pair"] / k1, 3)
                row["B=64 / kornia"] = round(row["5 vs 22 B=64 ms/pair"] / k64, 3)
        for when, k in zip(("before", "after"), kornia, strict=True):
            rows.append(
                {
                    "split": "",
                    "setting": f"kornia LightGlue {k['version']} (2D), tricks off,"
                    f" timed {when} ours",
                    "5 vs 22 B=1 ms/pair": round(k["fwd_b1_wall_ms_per_pair"], 3),
                    "5 vs 22 B=64 ms/pair": round(k["fwd_batch_wall_ms_per_pair"], 3),
                }
            )
    return rows


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--ckpt", default=str(DEMO_CKPT), help="checkpoint (make demo's)")
    p.add_argument("--threads", type=int, default=1, help="for the 5 vs 22 times")
    p.add_argument("--eval-threads", type=int, default=2, help="for the F1 passes")
    p.add_argument(
        "--depth-confidence", type=float, nargs="+", default=list(DEPTH_CONFIDENCES)
    )
    p.add_argument("--max-pairs", type=int, default=None, help="per test group")
    p.add_argument("--cut-pairs", type=int, default=256, help="5 vs 22 pairs")
    p.add_argument("--single", type=int, default=64, help="of them timed at B=1")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument(
        "--topic", default=None, help="result file (adaptive_demo, else adaptive)"
    )
    args = p.parse_args(argv)
    if args.topic is None:
        demo = Path(args.ckpt).resolve() == DEMO_CKPT.resolve()
        args.topic = "adaptive_demo" if demo else "adaptive"
    if not Path(args.ckpt).is_file():
        print(f"skipped: no checkpoint at {args.ckpt} (run make demo)")
        return
    rows = run(args)
    save(args.topic, rows, "python bench/bench_adaptive.py " + " ".join(argv or []))


if __name__ == "__main__":
    main(sys.argv[1:])
