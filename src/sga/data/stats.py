"""Dataset statistics of a ScanNet-SG layout (real or synthetic) beside the paper's.

N: nodes of a graph, D: VL feature dim.

Usage: ``python -m sga.data.stats DIR [--max-files K] [--max-maps K]`` prints
Markdown tables: per split and group the pair counts, node counts of graph 0 and
graph 1, the many-to-one ratio, the S2S overlap-ratio histogram, the matched-pair VL
cosine; per split the distinct labels and VL cosine statistics of the scan graphs
(topology maps), next to the paper's numbers and the real ScanNet-SG graph's.
A set in the compact layout (``shards/index.json``) is read from its shards; it
has no topology maps, so its scan-graph table is empty.
One file past 500 lines on purpose: one report, each statistic beside the
paper's number it is set against.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import torch

from sga.data.cache import Shard, is_compact, read_compact_index
from sga.data.durable import atomic_write
from sga.data.errors import exit_on_data_error
from sga.data.io import (
    PICKLE_NAME,
    load_scannet_sg_pickle,
    read_topology_map,
    write_json,
)
from sga.data.scene_graph import knn_edges
from sga.metrics.matching import DEFAULT_EMPTY, matching_metrics_per_sample

REAL_GRAPH = (
    Path(__file__).resolve().parents[3].parent
    / "shared"
    / "data"
    / "scannet-sg"
    / "scene0000_00"
    / "topology_map.json"
)
# Table 1, Sec. 5 and the appendix of the paper; VL cosines measured on REAL_GRAPH
PAPER = {
    "frame_nodes": 4.5,
    "scan_nodes": 22.2,
    "scan_nodes_range": (3, 66),
    "subscan_nodes": 17.3,
    "m2o_509": 3.2,
    "m2o_gpt": 5.0,
    "m2o_s2s": 0.0,
    "train_f2s": 557.0e3,
    "test_f2s": 118.6e3,
    "train_gpt": 87.9e3,
    "test_gpt": 26.9e3,
    "train_s2s": 13.4e3,
    "test_s2s": 3.4e3,
    "labels_509": 509,
    "labels_gpt": 3195,
    "label_ratio_gpt": 6.3,
    "vl_same": (0.958, 0.028),
    "vl_diff": (0.815, 0.069),
    "cossim_f1": {"self": 0.811, "cross": 0.620, "open_vocab": 0.381, "subscan": 0.502},
}
SPLIT_NAMES = ("training", "validation", "test")


def vl_cosine_stats(graphs: Iterable[tuple[np.ndarray, Sequence[str]]]) -> dict:
    """Cosine of VL features between nodes of one graph, same vs different label.

    Args:
        graphs: (vl `[N, D]`, names) per graph; pairs are taken within each graph
            and pooled over graphs.

    Returns:
        dict with same_mean, same_std, n_same, diff_mean, diff_std, diff_max, n_diff
        (NaN where there are no such pairs).
    """
    same, diff = [], []
    for vl, names in graphs:
        vl = np.asarray(vl, dtype=np.float64)
        if vl.shape[0] < 2:
            continue
        u = vl / np.linalg.norm(vl, axis=1, keepdims=True).clip(1e-12)
        c = u @ u.T
        iu = np.triu_indices(len(names), 1)
        lab = np.asarray(names, dtype=object)
        eq = lab[iu[0]] == lab[iu[1]]
        same.append(c[iu][eq])
        diff.append(c[iu][~eq])
    s = np.concatenate(same) if same else np.zeros(0)
    d = np.concatenate(diff) if diff else np.zeros(0)

    def m(x: np.ndarray, f) -> float:  # noqa: ANN001
        return float(f(x)) if x.size else float("nan")

    return {
        "same_mean": m(s, np.mean),
        "same_std": m(s, np.std),
        "n_same": int(s.size),
        "diff_mean": m(d, np.mean),
        "diff_std": m(d, np.std),
        "diff_max": m(d, np.max),
        "n_diff": int(d.size),
    }


def many_to_one_ratio(matches: Iterable[np.ndarray]) -> float:
    """Percent of matched graph-0 nodes whose target is shared with another node."""
    shared = total = 0
    for m in matches:
        m = np.asarray(m).reshape(-1)
        m = m[m >= 0]
        if m.size == 0:
            continue
        _, inv, cnt = np.unique(m, return_inverse=True, return_counts=True)
        shared += int((cnt[inv] > 1).sum())
        total += int(m.size)
    return 100.0 * shared / total if total else float("nan")


def _unit_rows(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    return x / np.linalg.norm(x, axis=1, keepdims=True).clip(1e-12)


def cosine_f1(
    samples: Sequence[dict], thresholds: Sequence[float], empty: str = DEFAULT_EMPTY
) -> np.ndarray:
    """Zero-shot "VLM CosSim" F1 per threshold `[K]`, averaged over samples.

    Each graph-0 node takes the graph-1 node of highest VL cosine if that cosine
    exceeds the threshold. Per sample the metric is :mod:`sga.metrics`' (the
    same code): TP = p = g != -1, FP = p != -1 and p != g, FN = g != -1 and
    p = -1, F1 = 2PR / (P + R); a sample with nothing to find and nothing
    predicted is scored by the convention `empty` (default: left out of the
    mean at that threshold).
    """
    th = np.asarray(thresholds, dtype=np.float64)[:, None]  # [K, 1]
    total, count = np.zeros(th.shape[0]), np.zeros(th.shape[0])
    for s in samples:
        c = _unit_rows(s["descriptors0"]) @ _unit_rows(s["descriptors1"]).T
        best, arg = c.max(1), c.argmax(1)
        g = np.asarray(s["matches0"]).reshape(-1)
        pred = np.where(best[None] > th, arg[None], -1)  # [K, M]
        f1 = matching_metrics_per_sample(  # the thresholds as a batch of K
            torch.from_numpy(pred),
            torch.from_numpy(np.broadcast_to(g, pred.shape).copy()),
            empty=empty,
        )["f1"].numpy()
        ok = ~np.isnan(f1)
        total += np.where(ok, f1, 0.0)
        count += ok
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def find_pickles(root: str | Path) -> dict[tuple[str, str], list[Path]]:
    """Pair pickles by (split, group); a flat `pkl/` gets split "all".

    Groups: self, cross, subscan, and open_vocab_self / open_vocab_cross for the
    `pkl_open_vocab/` folder.
    """
    root = Path(root)
    out: dict[tuple[str, str], list[Path]] = {}
    for folder, prefix in (("pkl", ""), ("pkl_open_vocab", "open_vocab_")):
        base = root / folder
        if not base.is_dir():
            continue
        split_dirs = [d for d in sorted(base.iterdir()) if d.is_dir()]
        files = [(d.name, p) for d in split_dirs for p in sorted(d.glob("*.pkl"))]
        files += [("all", p) for p in sorted(base.glob("*.pkl"))]
        for split, p in files:
            m = PICKLE_NAME.search(p.name)
            if m is None:
                continue
            out.setdefault((split, prefix + m["kind"]), []).append(p)
    return out


def pair_stats(samples: Sequence[dict]) -> dict:
    """Counts, node counts, many-to-one ratio, overlap histogram of pair samples."""
    n0 = np.array([len(s["keypoints0"]) for s in samples])
    n1 = np.array([len(s["keypoints1"]) for s in samples])
    out = {"pairs": len(samples)}
    for k, n in (("n0", n0), ("n1", n1)):
        out[k] = (float(n.mean()), int(n.min()), int(n.max())) if n.size else None
    ms = [np.asarray(s["matches0"]) for s in samples]
    out["m2o"] = many_to_one_ratio(ms)
    matched = sum(int((m >= 0).sum()) for m in ms)
    out["matched_frac0"] = matched / max(int(n0.sum()), 1)
    cos = []
    for s, m in zip(samples, ms, strict=True):
        ok = m >= 0
        if ok.any():
            a = np.asarray(s["descriptors0"], dtype=np.float64)[ok]
            b = np.asarray(s["descriptors1"], dtype=np.float64)[m[ok]]
            cos.append(
                (a * b).sum(1)
                / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1)).clip(1e-12)
            )
    c = np.concatenate(cos) if cos else np.zeros(0)
    out["match_cos"] = (float(c.mean()), float(c.std())) if c.size else None
    ratios = [float(s["overlap_ratio"]) for s in samples if "overlap_ratio" in s]
    if ratios:
        hist, _ = np.histogram(ratios, bins=10, range=(0, 1))
        out["overlap_hist"] = hist.tolist()
        out["overlap_mean"] = float(np.mean(ratios))
    return out


def _load(path: Path) -> list[dict]:
    return load_scannet_sg_pickle(path)


def shard_samples(shard: Shard) -> list[dict]:
    """The fields :func:`pair_stats` reads, for every pair of a shard (views of
    its arrays: VL features as stored, float16)."""
    ptr, vl = shard.graph_ptr, shard.nodes["vl"]
    out = []
    for i in range(len(shard)):
        g0, g1 = int(shard.g0[i]), int(shard.g1[i])
        a, b = int(shard.match_ptr[i]), int(shard.match_ptr[i + 1])
        s = {
            "keypoints0": range(ptr[g0 + 1] - ptr[g0]),  # only its length is read
            "keypoints1": range(ptr[g1 + 1] - ptr[g1]),
            "descriptors0": vl[ptr[g0] : ptr[g0 + 1]],
            "descriptors1": vl[ptr[g1] : ptr[g1 + 1]],
            "matches0": shard.matches[a:b],
        }
        if shard.info["task"] == "s2s":
            s["overlap_ratio"] = float(shard.overlap[i])
        out.append(s)
    return out


def _compact_groups(root: Path, max_files: int | None) -> dict:
    """:func:`pair_stats` per (split, group) of a compact set's shards."""
    _, by_split = read_compact_index(root)
    dirs: dict[tuple[str, str], list[Path]] = {}
    for split, rows in by_split.items():
        for d, _, group in rows:
            # groups as find_pickles names them (open_vocab_self, ...); other
            # names by the index's group
            m = PICKLE_NAME.search(d.name + ".pkl")
            dirs.setdefault((split, m["kind"] if m else group), []).append(d)
    groups = {}
    for key, ds in sorted(dirs.items()):
        ds = ds[:max_files] if max_files is not None else ds
        samples = [s for d in ds for s in shard_samples(Shard(d))]
        groups[key] = pair_stats(samples) | {"files": len(ds)}
    return groups


def map_stats(root: str | Path, max_maps: int | None = None) -> dict[str, dict]:
    """Per scan folder (`<split>/scans`, `test_open_vocab/scans`): labels, nodes, VL."""
    root = Path(root)
    out = {}
    for d in sorted(p for p in root.glob("*/scans") if p.is_dir()):
        files = sorted(d.glob("*/topology_map.json"))
        if max_maps is not None and len(files) > max_maps:
            idx = np.linspace(0, len(files) - 1, max_maps).round().astype(int)
            files = [files[i] for i in np.unique(idx)]
        graphs = [read_topology_map(f) for f in files]
        if not graphs:
            continue
        names = [n for g in graphs for n in g.names]
        sizes = np.array([g.num_nodes for g in graphs])
        out[d.parent.name] = {
            "maps": len(graphs),
            "labels": len(set(names)),
            "nodes": (float(sizes.mean()), int(sizes.min()), int(sizes.max())),
            "vl": vl_cosine_stats(
                (g.vl.numpy(), g.names)
                for g in graphs
                if g.vl is not None and g.vl.shape[1]
            ),
        }
    return out


def undirected_pairs(edge_index: np.ndarray) -> set[tuple[int, int]]:
    """Undirected node pairs `(i < j)` of directed edges `[2, E]`."""
    return {
        (min(a, b), max(a, b)) for a, b in np.asarray(edge_index).T.tolist() if a != b
    }


def edge_statistics(
    pos: np.ndarray,
    edge_index: np.ndarray,
    radii: Sequence[float] = (2.0, 3.0),
    ks: Sequence[int] = (4, 8, 12, 16),
) -> dict:
    """How a graph's edges were made, read from the graph itself.

    Args:
        pos: node positions `[N, 3]`.
        edge_index: its edges `[2, E]` (either direction; read as undirected).
        radii: distances (metres) to test the edges against.
        ks: kNN sizes to compare with (sga's :func:`sga.data.scene_graph.knn_edges`
            capped at each radius).

    Returns:
        `nodes`, `edges` (undirected pairs), `length` (median, max in metres),
        `degree` (mean, min, max over nodes, undirected), `radius` (per radius: the
        object pairs closer than it, the share of them that are edges, which is 1.0
        for a radius graph, and the edges longer than it) and `knn` (per "k@r": the
        undirected pairs kNN makes, the share of the graph's edges among them
        (recall) and of them among the graph's edges (precision)).
    """
    pos = np.asarray(pos, dtype=np.float64)
    n = len(pos)
    have = undirected_pairs(edge_index)
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    length = np.array([d[a, b] for a, b in have]) if have else np.zeros(0)
    degree = np.zeros(n, dtype=np.int64)
    for a, b in have:
        degree[[a, b]] += 1
    radius = {}
    for r in radii:
        near = {(a, b) for a, b in zip(*np.nonzero(np.triu(d < r, 1)))}
        radius[f"{r:g}"] = {
            "pairs": len(near),
            "share_that_are_edges": len(near & have) / len(near) if near else 1.0,
            "edges_longer": int((length >= r).sum()),
        }
    knn = {}
    t = torch.as_tensor(pos)
    for r in radii:
        for k in ks:
            made = undirected_pairs(knn_edges(t, k=k, max_dist=r).numpy())
            both = len(made & have)
            knn[f"{k}@{r:g}"] = {
                "pairs": len(made),
                "recall": both / len(have) if have else 1.0,
                "precision": both / len(made) if made else 1.0,
            }
    return {
        "nodes": n,
        "edges": len(have),
        "length": {
            "median": float(np.median(length)) if len(length) else 0.0,
            "max": float(length.max()) if len(length) else 0.0,
        },
        "degree": {
            "mean": float(degree.mean()) if n else 0.0,
            "min": int(degree.min()) if n else 0,
            "max": int(degree.max()) if n else 0,
        },
        "radius": radius,
        "knn": knn,
    }


def real_graph_stats(path: Path = REAL_GRAPH) -> dict | None:
    """VL cosine statistics of the real ScanNet-SG graph (None when absent)."""
    if not Path(path).exists():
        return None
    g = read_topology_map(path)
    return vl_cosine_stats([(g.vl.numpy(), g.names)]) | {
        "nodes": g.num_nodes,
        "labels": len(set(g.names)),
        "graph": edge_statistics(g.pos.numpy(), g.edge_index.numpy()),
    }


def dataset_stats(
    root: str | Path, max_files: int | None = None, max_maps: int | None = 400
) -> dict:
    """All statistics of a dataset root (see the module docstring)."""
    root = Path(root)
    if is_compact(root):
        return {
            "root": str(root),
            "groups": _compact_groups(root, max_files),
            "maps": {},
            "real": real_graph_stats(),
        }
    groups = {}
    for key, files in sorted(find_pickles(root).items()):
        if max_files is not None:
            files = files[:max_files]
        samples = [s for f in files for s in _load(f)]
        groups[key] = pair_stats(samples) | {"files": len(files)}
    return {
        "root": str(root),
        "groups": groups,
        "maps": map_stats(root, max_maps),
        "real": real_graph_stats(),
    }


def _fmt_n(x: tuple | None) -> str:
    return "-" if x is None else f"{x[0]:.1f} ({x[1]}-{x[2]})"


def _paper_nodes(group: str) -> str:
    if group == "subscan":
        return f"{PAPER['subscan_nodes']} / {PAPER['subscan_nodes']}"
    return f"{PAPER['frame_nodes']} / {PAPER['scan_nodes']} (3-66)"


def to_markdown(st: dict) -> str:
    """Format :func:`dataset_stats` output as Markdown tables."""
    lines = [
        f"# Dataset statistics: `{st['root']}`",
        "",
        "## Pairs (graph 0 = frame or subscan, graph 1 = scan or subscan)",
        "",
        "| split | group | pairs | nodes g0 mean (min-max) | nodes g1 mean "
        "(min-max) | paper g0 / g1 | M2O % | paper M2O % | matched g0 % "
        "| matched-pair VL cos |",
        "|---|---|---:|---|---|---|---:|---:|---:|---|",
    ]
    for (split, group), g in st["groups"].items():
        pm = {"subscan": PAPER["m2o_s2s"]}.get(
            group, PAPER["m2o_gpt"] if "open_vocab" in group else PAPER["m2o_509"]
        )
        mc = (
            "-"
            if g["match_cos"] is None
            else f"{g['match_cos'][0]:.3f} ± {g['match_cos'][1]:.3f}"
        )
        lines.append(
            f"| {split} | {group} | {g['pairs']} | {_fmt_n(g['n0'])} | "
            f"{_fmt_n(g['n1'])} | {_paper_nodes(group)} | {g['m2o']:.2f} | {pm} | "
            f"{100 * g['matched_frac0']:.1f} | {mc} |"
        )
    lines += [
        "",
        f"Paper sizes: F2S {PAPER['train_f2s'] / 1e3:.1f}k training / "
        f"{PAPER['test_f2s'] / 1e3:.1f}k test pairs (ScanNet-SG-509), "
        f"{PAPER['train_gpt'] / 1e3:.1f}k / {PAPER['test_gpt'] / 1e3:.1f}k "
        f"(GPT), S2S {PAPER['train_s2s'] / 1e3:.1f}k / "
        f"{PAPER['test_s2s'] / 1e3:.1f}k.",
    ]
    hists = [(k, g) for k, g in st["groups"].items() if "overlap_hist" in g]
    if hists:
        lines += [
            "",
            "## S2S node-overlap ratio (10 bins over [0, 1])",
            "",
            "| split | mean | histogram |",
            "|---|---:|---|",
        ]
        for (split, _), g in hists:
            lines.append(
                f"| {split} | {g['overlap_mean']:.3f} | "
                f"{' '.join(map(str, g['overlap_hist']))} |"
            )
    lines += [
        "",
        "## Scan graphs (topology maps)",
        "",
        "| folder | maps | nodes mean (min-max) | distinct labels | VL cos same "
        "label | VL cos different label (max) |",
        "|---|---:|---|---:|---|---|",
    ]

    def vl(v: dict) -> tuple[str, str]:
        return (
            f"{v['same_mean']:.3f} ± {v['same_std']:.3f} (n={v['n_same']})",
            f"{v['diff_mean']:.3f} ± {v['diff_std']:.3f} ({v['diff_max']:.3f})",
        )

    for name, m in st["maps"].items():
        a, b = vl(m["vl"])
        lines.append(
            f"| {name} | {m['maps']} | {_fmt_n(m['nodes'])} | "
            f"{m['labels']} | {a} | {b} |"
        )
    if st.get("real"):
        a, b = vl(st["real"])
        r = st["real"]
        lines.append(
            f"| real scene0000_00 (measured) | 1 | {r['nodes']} | "
            f"{r['labels']} | {a} | {b} |"
        )
    s, d = PAPER["vl_same"], PAPER["vl_diff"]
    lines.append(
        f"| paper / data README | - | {PAPER['scan_nodes']} (3-66) | "
        f"{PAPER['labels_509']} (GPT {PAPER['labels_gpt']}) | "
        f"{s[0]} ± {s[1]} | {d[0]} ± {d[1]} |"
    )
    if "test" in st["maps"] and "test_open_vocab" in st["maps"]:
        r = st["maps"]["test_open_vocab"]["labels"] / max(
            st["maps"]["test"]["labels"], 1
        )
        lines += [
            "",
            f"Open-vocabulary label ratio (test): {r:.1f}x "
            f"(paper {PAPER['label_ratio_gpt']}x).",
        ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict:
    """Command line entry point; returns the statistics."""
    p = argparse.ArgumentParser(
        prog="python -m sga.data.stats", description="ScanNet-SG dataset statistics"
    )
    p.add_argument(
        "root",
        type=Path,
        nargs="?",
        help="dataset root (default: the synthetic set of --synth-preset, made "
        "where the DataModule makes it, generated if missing)",
    )
    p.add_argument("--synth-preset", default="default")
    p.add_argument(
        "--max-files",
        type=int,
        default=None,
        help="read at most this many pkl files (or shards) per group",
    )
    p.add_argument(
        "--max-maps",
        type=int,
        default=400,
        help="read at most this many topology maps per folder",
    )
    p.add_argument("--out", type=Path, help="also write stats.md and stats.json here")
    a = p.parse_args(argv)
    root = a.root
    if root is None:
        from sga.data.datamodule import ScanNetSGDataModule

        dm = ScanNetSGDataModule(synth_preset=a.synth_preset)
        dm.prepare_data()
        root = dm.data_root
    with exit_on_data_error("sga.data.stats"):
        st = dataset_stats(root, a.max_files, a.max_maps)
    md = to_markdown(st)
    print(md, end="")
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
        with atomic_write(a.out / "stats.md", "w") as f:
            f.write(md)
        groups = {f"{split}/{g}": v for (split, g), v in st["groups"].items()}
        write_json(a.out / "stats.json", {"results": {**st, "groups": groups}})
    return st


if __name__ == "__main__":
    main()
