"""Scene retrieval time per query: CLS Top-K filter + weighted rerank (paper Table 7).

Ours L (DGSA + cosine matcher) and Ours H (DGSA + LightGlue3D) at paper width (512,
8 heads, 4 DGSA layers; H: 9 matcher layers), CLS module of 2 layers (on its own
DGSA encoder, or sharing the alignment encoder: init_from + freeze_encoder), MCF,
untrained weights (timing only). Random database of 100 scan graphs (~22 nodes) and
frame queries (~5 nodes), indexed once; a query's time covers its encoding, its
CLS, the Top-K filter, matching the K candidates in one batch and MCF.

Run: `.venv/bin/python bench/bench_retrieval.py [--device cuda]` (one CPU thread).
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import save  # noqa: E402
from sga.data.scene_graph import knn_edges  # noqa: E402
from sga.index import build_database, rerank  # noqa: E402
from sga.lit import PairModel  # noqa: E402
from sga.models import CosineMatcher, DGSAEncoder, LightGlue3D, SceneEmbedding  # noqa: E402
from sga.models.retrieval_model import SceneRetrievalModel  # noqa: E402


def random_graph(n: int, g: torch.Generator) -> dict[str, torch.Tensor]:
    pos = torch.rand(n, 3, generator=g) * torch.tensor([6.0, 5.0, 2.5])
    return {
        "pos": pos,
        "vl": torch.randn(n, 256, generator=g),
        "text": torch.randn(n, 384, generator=g),
        "size": torch.rand(n, 3, generator=g),
        "edge_index": knn_edges(pos, 4, 3.0),
    }


def encoder() -> DGSAEncoder:
    return DGSAEncoder(heads=8, layers=4, dropout=0.1, width=512, out_dim=512)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--db", type=int, default=100)
    ap.add_argument("--queries", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    db_graphs = [
        random_graph(int(torch.randint(18, 27, (1,), generator=g)), g)
        for _ in range(args.db)
    ]
    queries = [
        random_graph(int(torch.randint(3, 8, (1,), generator=g)), g)
        for _ in range(args.queries)
    ]
    models = {
        "Ours L": PairModel(encoder(), CosineMatcher(512)),
        "Ours H": PairModel(encoder(), LightGlue3D(512, layers=9, heads=4)),
    }
    rows = []
    for (name, model), shared in itertools.product(models.items(), (False, True)):
        model = model.to(args.device).eval()
        # own CLS encoder, or the alignment encoder (init_from + freeze_encoder)
        enc = model.encoder if shared else encoder()
        retrieval = SceneRetrievalModel(enc, SceneEmbedding(512, 8, 2))
        retrieval = retrieval.to(args.device).eval()
        db = build_database(model, db_graphs, retrieval)
        runs = [("weighted", k) for k in (5, 10, 20)]
        if shared:
            runs.append(("baseline", args.db))
        for method, k in runs:
            rerank(model, queries[0], db, method, k, retrieval)  # warm-up
            times = []
            for _ in range(args.repeats):
                for q in queries:
                    r = rerank(model, q, db, method, k, retrieval, allocator="mcf")
                    times.append(r["time_s"])
            label = (
                f"Top {k} + weighted rerank"
                if method == "weighted"
                else f"baseline (match all {k})"
            )
            rows.append(
                {
                    "model": name,
                    "CLS encoder": "shared" if shared else "own",
                    "method": label,
                    "K": k,
                    "ms/query (median)": f"{1e3 * statistics.median(times):.1f}",
                    "ms/query (mean)": f"{1e3 * statistics.fmean(times):.1f}",
                }
            )
    cmd = "python bench/bench_retrieval.py" + (
        f" --device {args.device}" if args.device != "cpu" else ""
    )
    save("retrieval", rows, cmd)


if __name__ == "__main__":
    main()
