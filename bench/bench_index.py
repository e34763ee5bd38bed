"""Scene retrieval at archive scale: the CLS index (exact vs FAISS IVF vs FAISS
HNSW) at 10^4, 10^5 and 10^6 stored scenes, and the end-to-end L query on one
core.

1. Real encodings: `--rooms` synthetic rooms outside the dataset's scene indices
   (default-preset rooms, 2-4 scans each: `sga.data.synth.generate.scene_graphs`;
   1,200 rooms, about 3,500 scans, take ~10 min to render on two cores here),
   every scan graph and one frame graph per scan encoded by the L alignment
   checkpoint's encoder, the CLS by a retrieval head on that shared encoder.
2. The CLS distribution is fitted on those encodings as a two-level Gaussian
   (room means around the global mean; scans around their room), and 10^5 and
   10^6 stored vectors are drawn from it (rooms of 3 scans); the 10^4 row uses
   the real encodings themselves. Queries: the real frame CLS vectors, whose
   offset from their own scan is added to drawn scans for the larger rows.
3. For each size: recall of the IVF and HNSW Top-20 against exact Top-20 and ms
   per query of the filter alone (batch 1, one thread) for nprobe 8-256, for
   ef_search 16-256 and for the exact scan; at the smallest nprobe / ef_search
   reaching recall 0.95, the end-to-end L query (encode + CLS + filter + L
   rerank of the K = 20 candidates read from the disk index + MCF) with the
   candidates' graphs taken from the real encoded store (id mod its size);
   build and load time (HNSW: its stored links restored and checked), memory
   and disk per stored scene.

Run: ``python bench/bench_index.py [--sizes 10000 100000 1000000] [--ckpt L.ckpt]
[--retrieval-ckpt R.ckpt]``. Without `--ckpt` the L demo of
``bench/bench_variants.py l_loss`` is used when it exists, else an untrained
L demo encoder (timing is the same; the CLS distribution is then that of an
untrained encoder and is said so in the result). The rendered and encoded real
part is kept in `--work` and reused.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import save  # noqa: E402
from sga.index import SceneIndex, build_index, rerank  # noqa: E402
from sga.models.retrieval_model import SceneRetrievalModel  # noqa: E402
from sga.pipelines.aligner import Aligner  # noqa: E402
from sga.pipelines.retrieval_eval import load_retrieval_model, share_encoder  # noqa: E402

L_DEMO = Path("runs/bench_l_loss/infonce_s0/done.json")
K = 20
NPROBES = (8, 16, 32, 64, 128, 256)  # IVF cells scanned per query, swept
EFS = (16, 32, 64, 128, 256, 384, 512)  # HNSW candidates kept per query, swept


_STATE: dict = {}


def _init(feats, cfg, seed) -> None:
    _STATE.update(feats=feats, cfg=cfg, seed=seed)


_FIELDS = ("ids", "names", "pos", "vl", "text", "size", "rot")


def _plain(g) -> dict:
    """A SceneGraph as plain numpy (tensors would cross the pool as shared
    file descriptors, thousands of them)."""
    return {
        k: (v.numpy() if hasattr(v, "numpy") else v)
        for k in _FIELDS
        if (v := getattr(g, k)) is not None
    }


def _graphs_of(room) -> list:
    from sga.data.synth.scenes import scene_graphs

    s = _STATE
    out = scene_graphs(room, s["feats"], s["cfg"], s["seed"], frames=1)
    return [(_plain(scan), [_plain(v) for v in views]) for scan, views in out]


def rooms_and_graphs(
    n_rooms: int, seed: int, workers: int = 2
) -> tuple[list, list, list[int]]:
    """Scan SceneGraphs, one frame SceneGraph per scan, and the room of each."""
    import multiprocessing as mp

    from sga.data.synth.label_features import label_features
    from sga.data.synth.presets import make_config
    from sga.data.synth.room import make_room

    cfg = make_config("default")
    rooms = [make_room(50_000 + i, "test", seed, cfg, False) for i in range(n_rooms)]
    strings = sorted(set().union(*(r.strings() for r in rooms)))
    feats = label_features(strings, seed, cfg)
    with mp.get_context("spawn").Pool(
        workers, initializer=_init, initargs=(feats, cfg, seed)
    ) as pool:
        per_room = pool.map(_graphs_of, rooms, chunksize=8)
    from sga.data.scene_graph import SceneGraph

    scans, frames, room_of = [], [], []
    for r, graphs in enumerate(per_room):
        for scan, views in graphs:
            if len(scan["ids"]) < 2 or not views:
                continue
            scans.append(SceneGraph(**scan))
            frames.append(SceneGraph(**views[0]))
            room_of.append(r)
    return scans, frames, room_of


def models(ckpt: str | None, retrieval_ckpt: str | None) -> tuple:
    """(aligner, retrieval model sharing its encoder, what they are)."""
    from sga.models import SceneEmbedding

    if ckpt is None and L_DEMO.exists():
        ckpt = json.loads(L_DEMO.read_text())["ckpt"]
    if ckpt is None:
        from sga.models import CosineMatcher, DGSAEncoder, PairModel

        torch.manual_seed(0)
        enc = DGSAEncoder(heads=8, layers=2, width=128, out_dim=128, learn_missing=True)
        aligner = Aligner(PairModel(enc, CosineMatcher(128)))
        what = "untrained L demo encoder"
    else:
        aligner = Aligner.load(ckpt)
        what = f"L checkpoint {ckpt}"
    enc = aligner.model.encoder
    if retrieval_ckpt is not None:
        rm = load_retrieval_model(retrieval_ckpt)
        shared = share_encoder(aligner.model, rm)
        what += f", CLS {retrieval_ckpt} ({'shared' if shared else 'own'} encoder)"
    else:
        torch.manual_seed(0)
        rm = SceneRetrievalModel(enc, SceneEmbedding(enc.out_dim, heads=8, layers=2))
        what += ", untrained CLS head (seed 0)"
    return aligner, rm.eval(), what


def fit_two_level(cls: np.ndarray, room_of: np.ndarray) -> dict:
    """Global mean, room-mean covariance and within-room covariance."""
    rooms = np.unique(room_of)
    means = np.stack([cls[room_of == r].mean(0) for r in rooms])
    within = np.concatenate([cls[room_of == r] - means[i] for i, r in enumerate(rooms)])
    return {
        "mu": means.mean(0),
        "between": np.cov(means, rowvar=False),
        "within": np.cov(within, rowvar=False),
    }


def draw(fit: dict, n: int, rng: np.random.Generator, scans: int = 3) -> np.ndarray:
    """`n` unit CLS vectors: rooms of `scans` scans from the fitted Gaussians."""
    d = len(fit["mu"])
    rooms = -(-n // scans)
    lb = np.linalg.cholesky(fit["between"] + 1e-9 * np.eye(d))
    lw = np.linalg.cholesky(fit["within"] + 1e-9 * np.eye(d))
    centre = fit["mu"] + rng.standard_normal((rooms, d)) @ lb.T
    x = np.repeat(centre, scans, axis=0)[:n] + rng.standard_normal((n, d)) @ lw.T
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


def unit(x: np.ndarray) -> np.ndarray:
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


def filter_ms(index: SceneIndex, queries: np.ndarray) -> float:
    """Median ms of one query's Top-K search (batch 1)."""
    index.search(queries[:1], K)  # builds the structure
    times = []
    for q in queries:
        t = time.perf_counter()
        index.search(q[None], K)
        times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times)


def real_encodings(aligner, rm, a, work: Path) -> tuple:
    """(store index of the real scans, query CLS [Q, Dc], room of each scan,
    the first `a.e2e_queries` query graphs); made once and reused from `work`."""
    cached = work / "queries.pt"
    if (work / "real" / "index.json").exists() and cached.exists():
        doc = torch.load(cached, weights_only=True)
        real = SceneIndex.load(work / "real")
        real.check_encoder(aligner.model.encoder)
        if len(real) == len(doc["room"]) and doc["rooms"] == a.rooms:
            print(f"reusing {len(real)} encoded scans from {work}", flush=True)
            return real, doc["q_cls"].numpy(), doc["room"].numpy(), doc["graphs"]
    t = time.perf_counter()
    scans, frames, room_of = rooms_and_graphs(a.rooms, seed=0, workers=a.workers)
    gen_s = time.perf_counter() - t
    print(f"{len(scans)} scans of {a.rooms} rooms in {gen_s:.0f} s", flush=True)
    db_graphs = [aligner.graph_data(g) for g in scans]
    q_graphs = [aligner.graph_data(g) for g in frames]
    names = [f"room{r:05d}_scan{i:05d}" for i, r in enumerate(room_of)]
    t = time.perf_counter()
    real = build_index(aligner.model, db_graphs, rm, names, kind="flat")
    print(f"encoded {len(real)} scans in {time.perf_counter() - t:.0f} s", flush=True)
    real.save(work / "real", overwrite=True)
    real = SceneIndex.load(work / "real")
    with torch.no_grad():
        q_cls = torch.cat(
            [
                rm.embed_graphs(q_graphs[i : i + 256])
                for i in range(0, len(q_graphs), 256)
            ]
        )
    doc = {
        "q_cls": q_cls,
        "room": torch.tensor(room_of),
        "rooms": a.rooms,
        "graphs": q_graphs[: a.e2e_queries],
    }
    torch.save(doc, cached)
    return real, q_cls.numpy(), np.asarray(room_of), doc["graphs"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", type=int, nargs="+", default=[10**4, 10**5, 10**6])
    ap.add_argument("--rooms", type=int, default=1200, help="rooms encoded (real)")
    ap.add_argument("--workers", type=int, default=2, help="processes rendering rooms")
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--e2e-queries", type=int, default=30)
    ap.add_argument("--ckpt", default=None)
    ap.add_argument("--retrieval-ckpt", default=None)
    ap.add_argument("--work", default="runs/bench_index")
    a = ap.parse_args()
    torch.set_num_threads(1)
    import faiss

    faiss.omp_set_num_threads(1)
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)

    aligner, rm, what = models(a.ckpt, a.retrieval_ckpt)
    real, q_cls, room, q_graphs = real_encodings(aligner, rm, a, work)
    a.models, a.q_graphs = (aligner, rm), q_graphs
    cls = np.asarray(real.vectors())
    offset = q_cls - cls  # frame vs its own scan (one frame per scan)
    fit = fit_two_level(cls, room)
    store_bytes = real.disk_bytes() - cls.nbytes  # the graphs' part per scene
    rows = []
    for size in a.sizes:
        if size <= len(cls):
            vecs, qv = cls[:size], unit(q_cls[: min(a.queries, size)])
            truth_ids = np.arange(len(qv))
        else:
            vecs = draw(fit, size, rng)
            truth_ids = rng.choice(size, a.queries, replace=False)
            pick = rng.integers(0, len(offset), a.queries)
            qv = unit(vecs[truth_ids] + offset[pick])
        names_s = [str(i) for i in range(size)]
        flat = SceneIndex(vecs.shape[1], 1, kind="flat")
        flat.add(vecs, names_s, _empty_db(size))
        ex = flat.search(qv, K)[1].numpy()
        hit = float(np.mean([t_ in set(x) for t_, x in zip(truth_ids, ex)]))
        ms_flat = filter_ms(flat, qv[:50])
        del flat
        row = {
            "stored scenes": size,
            "CLS vectors": "real" if size <= len(cls) else "drawn (fit)",
            "filter ms exact": round(ms_flat, 3),
            "exact top-20 holds the scan": round(hit, 3),
        }
        for kind, knob, values, setter in (
            ("ivf", "nprobe", NPROBES, SceneIndex.set_nprobe),
            ("hnsw", "ef_search", EFS, SceneIndex.set_ef_search),
        ):
            row.update(
                bench_kind(kind, knob, values, setter, vecs, qv, ex, truth_ids, a, real)
            )
        row.update(
            {
                "disk B/scene (graph)": round(store_bytes / len(real)),
                "RAM B/scene (CLS)": vecs.shape[1] * 4,
                "peak RSS GB": round(
                    resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2
                ),
            }
        )
        rows.append(row)
        print(rows[-1], flush=True)
    # an untrained model's CLS vectors are another distribution (timing carries
    # over, recall does not): kept apart from the trained models' result
    trained = a.retrieval_ckpt is not None
    save(
        "scene_index" if trained else "scene_index_untrained",
        [{"models": what, **r} for r in rows],
        "python bench/bench_index.py --sizes "
        + " ".join(map(str, a.sizes))
        + (f" --rooms {a.rooms}" if a.rooms != 1200 else "")
        + (f" --retrieval-ckpt {a.retrieval_ckpt}" if trained else ""),
    )


def bench_kind(kind, knob, values, setter, vecs, qv, ex, truth, a, real) -> dict:
    """One approximate index over `vecs`: the recall / ms sweep of `knob`, the
    end-to-end L query at the smallest value reaching recall 0.95 (and how often
    its Top-20 holds the query's own scan, beside the exact search's), build,
    save and load times, disk per scene."""
    size = len(vecs)
    work = Path(a.work)
    idx = SceneIndex(vecs.shape[1], 1, kind=kind, encoder="0" * 16)  # no encoder
    idx.add(vecs, [str(i) for i in range(size)], _empty_db(size))
    t = time.perf_counter()
    idx.search(qv[:1], K)
    build_s = time.perf_counter() - t
    sweep = {}
    for v in values:
        setter(idx, v)
        got = idx.search(qv, K)[1].numpy()
        rec = float(np.mean([len(set(x) & set(y)) / K for x, y in zip(ex, got)]))
        sweep[v] = (rec, filter_ms(idx, qv[:50]))
    chosen = next((v for v in values if sweep[v][0] >= 0.95), values[-1])
    setter(idx, chosen)
    got = idx.search(qv, K)[1].numpy()
    holds = float(np.mean([t in set(x) for t, x in zip(truth, got)]))
    t = time.perf_counter()
    idx.save(work / f"{kind}_{size}", overwrite=True)
    save_s = time.perf_counter() - t
    disk = idx.disk_bytes() / size
    del idx
    t = time.perf_counter()
    idx = SceneIndex.load(work / f"{kind}_{size}")
    idx.search(qv[:1], K)  # IVF: vectors added to cells; HNSW: links restored
    load_s = time.perf_counter() - t
    # end to end: the filter over `size` vectors, candidates' graphs from the
    # real encoded store (id mod its size)
    e2e, view = [], _Mod(idx, real)
    aligner, rm = a.models
    for qi in range(min(a.e2e_queries, len(a.q_graphs))):
        res = rerank(
            aligner.model, a.q_graphs[qi], view, "weighted", k=K, retrieval_model=rm
        )
        e2e.append(res["time_s"])
    name = kind.upper()
    extra = {"IVF cells": len(idx.centroids)} if kind == "ivf" else {}
    return {
        **extra,
        f"{name} recall@20 / filter ms by {knob}": ", ".join(
            f"{v}: {r:.3f} / {ms:.2f}" for v, (r, ms) in sweep.items()
        ),
        f"{name} {knob} (recall >= 0.95)": chosen,
        f"recall@20 {name} vs exact": round(sweep[chosen][0], 4),
        f"filter ms {name}": round(sweep[chosen][1], 3),
        f"{name} top-20 holds the scan": round(holds, 3),
        f"end-to-end L ms ({name})": round(1e3 * statistics.median(e2e), 1),
        f"{name} build s": round(build_s, 1),
        f"{name} save s": round(save_s, 1),
        f"{name} load + first search s": round(load_s, 1),
        f"disk B/scene (CLS + {name})": round(disk),
    }


def _empty_db(n: int):
    """A Database of `n` one-node graphs (the drawn rows store no real graphs)."""
    from sga.index import Database

    return Database(
        pos=torch.zeros(n, 1, 3),
        desc=torch.zeros(n, 1, 1),
        mask=torch.ones(n, 1, dtype=torch.bool),
        cls=None,
    )


class _Mod:
    """An index of `size` CLS vectors whose candidates' graphs are read from the
    real encoded store (stored id mod its size): the search is the real IVF one,
    the graphs come from disk as in a full index."""

    def __init__(self, index: SceneIndex, store: SceneIndex) -> None:
        self.index, self.store = index, store

    def search(self, q, k):
        scores, ids = self.index.search(q, k)
        return scores, ids % len(self.store)

    def graphs(self, ids, device="cpu"):
        return self.store.graphs(ids, device)


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
