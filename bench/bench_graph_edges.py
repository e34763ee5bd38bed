"""How scene-graph edges are made: the real ScanNet-SG map against sga's kNN.

Reads the real `topology_map.json` of `../shared/data/scannet-sg` (skipped with a
reason when absent) and the scan maps of the default synthetic set (generated
when missing, like `make demo`), and reports per graph source:

- the real map's own edges: count, lengths, node degree, and the share of the
  object pairs closer than 2 m / 3 m that are edges (1.0 for a radius graph);
- for sga's kNN edges with k in 4, 8, 16, 24 capped at 2 m and 3 m: the edges
  per node, and on the real map the share of its edges they recover (recall) and
  of theirs that it has (precision).

Run: ``python bench/bench_graph_edges.py`` (seconds). The effect of the choice on
a trained model is the ``graph`` comparison of `bench/bench_variants.py`.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import save  # noqa: E402
from sga.data.io import read_topology_map  # noqa: E402
from sga.data.scene_graph import knn_edges  # noqa: E402
from sga.data.stats import (  # noqa: E402
    REAL_GRAPH,
    edge_statistics,
    undirected_pairs,
)

KS = (4, 8, 16, 24)
RADII = (2.0, 3.0)
MAX_SYNTH_MAPS = 200


def _degree(pos: np.ndarray, k: int, r: float) -> float:
    """Mean undirected degree of sga's kNN graph (k within r) on `pos`."""
    e = knn_edges(torch.as_tensor(pos, dtype=torch.float64), k=k, max_dist=r)
    pairs = undirected_pairs(e.numpy())
    return 2 * len(pairs) / max(len(pos), 1)


def _synthetic_maps() -> list[np.ndarray]:
    from sga.data.datamodule import ScanNetSGDataModule

    dm = ScanNetSGDataModule()
    dm.prepare_data()
    files = sorted((dm.data_root / "training" / "scans").glob("*/topology_map.json"))
    pick = np.unique(np.linspace(0, len(files) - 1, MAX_SYNTH_MAPS).round().astype(int))
    return [read_topology_map(files[i]).pos.numpy() for i in pick]


def main() -> int:
    rows = []
    if REAL_GRAPH.exists():
        g = read_topology_map(REAL_GRAPH)
        st = edge_statistics(g.pos.numpy(), g.edge_index.numpy(), RADII, KS)
        rows.append(
            {
                "graph": f"real map ({st['nodes']} objects)",
                "edges": "its own",
                "edges per node": f"{st['degree']['mean']:.1f} "
                f"({st['degree']['min']}-{st['degree']['max']})",
                "real edges recovered": "1.00",
                "precision": "1.00",
                "note": "pairs closer than 2 m / 3 m that are edges: "
                + " / ".join(
                    f"{st['radius'][f'{r:g}']['share_that_are_edges']:.2f}"
                    for r in RADII
                )
                + f"; length median {st['length']['median']:.2f} m, "
                f"max {st['length']['max']:.2f} m (node positions)",
            }
        )
        for r in RADII:
            for k in KS:
                kn = st["knn"][f"{k}@{r:g}"]
                rows.append(
                    {
                        "graph": "real map",
                        "edges": f"kNN k={k}, <= {r:g} m",
                        "edges per node": f"{2 * kn['pairs'] / st['nodes']:.1f}",
                        "real edges recovered": f"{kn['recall']:.2f}",
                        "precision": f"{kn['precision']:.2f}",
                        "note": "sga default" if (k, r) == (4, 3.0) else "",
                    }
                )
    else:
        print(f"skipped the real map: {REAL_GRAPH} is absent")
    maps = _synthetic_maps()
    sizes = np.array([len(p) for p in maps])
    for r in RADII:
        for k in KS:
            deg = np.array([_degree(p, k, r) for p in maps])
            rows.append(
                {
                    "graph": f"synthetic scans ({len(maps)}, "
                    f"{sizes.mean():.1f} objects)",
                    "edges": f"kNN k={k}, <= {r:g} m",
                    "edges per node": f"{deg.mean():.1f} ({deg.min():.1f}-"
                    f"{deg.max():.1f})",
                    "real edges recovered": "",
                    "precision": "",
                    "note": "sga default" if (k, r) == (4, 3.0) else "",
                }
            )
    save("graph_edges", rows, "python bench/bench_graph_edges.py")
    return 0


if __name__ == "__main__":
    sys.exit(main())
