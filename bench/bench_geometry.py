"""Seconds per scan for graph building and per pair for each registration method.

Run: `.venv/bin/python bench/bench_geometry.py [--repeats 3]` (needs
`../shared/data/scannet`). Registration pairs: the x < median half of scene0000_00
moved by a random rigid motion (any rotation, <= 5 m), registered to the full scan
with ground-truth instance pairs; plus scene0000_01 -> scene0000_00 (fpfh).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import median_time, save  # noqa: E402

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "scannet"


def main() -> None:
    from scipy.spatial.transform import Rotation

    from sga.geometry import (
        graph_from_labelled_points,
        instance_names,
        load_scan,
        register,
        register_with_instances,
        rre_deg,
        rte_m,
    )
    from sga.geometry.frames import frame_graph, load_posed_frames

    p = argparse.ArgumentParser()
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--motions", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(1)
    if not (DATA / "scans").is_dir():
        raise SystemExit(f"{DATA} not available")
    rows = []
    scans = {s: load_scan(DATA / "scans" / s) for s in ("scene0000_00", "scene0000_01")}
    for sid, sc in scans.items():
        names = instance_names(sc.instance_ids, sc.sem_labels)
        graph_from_labelled_points(sc.xyz, sc.instance_ids, names)  # warm SBERT cache
        for text in (False, True):
            t = median_time(
                lambda sc=sc, names=names, text=text: graph_from_labelled_points(
                    sc.xyz, sc.instance_ids, names, text=text
                ),
                repeats=args.repeats,
            )
            rows.append(
                {
                    "task": f"graph {sid}" + (" +text(cached)" if text else ""),
                    "points": len(sc.xyz),
                    "seconds": round(t, 3),
                    "rre_deg": "",
                    "rte_m": "",
                }
            )
    a = scans["scene0000_00"]
    names = instance_names(a.instance_ids, a.sem_labels)
    sg = graph_from_labelled_points(a.xyz, a.instance_ids, names, text=False)
    frames, _ = load_posed_frames(DATA / "posed_images" / "scannet_infos.pkl")
    t = median_time(
        lambda: [
            frame_graph(a.xyz, a.instance_ids, names, f, sg, text=False) for f in frames
        ],
        repeats=args.repeats,
    )
    rows.append(
        {
            "task": "frame graph (per frame)",
            "points": len(a.xyz),
            "seconds": round(t / len(frames), 3),
            "rre_deg": "",
            "rte_m": "",
        }
    )
    half = a.xyz[:, 0] < np.median(a.xyz[:, 0])
    ids_half = a.instance_ids[half]
    pairs = [
        (int(i), int(i))
        for i in np.unique(ids_half)
        if i
        and (ids_half == i).sum() / (a.instance_ids == i).sum() > 0.9
        and names[int(i)] not in {"wall", "floor", "ceiling"}
    ]
    for method in ("points", "fpfh", "one2one_fpfh", "cropped_fpfh"):
        times, rre, rte = [], [], []
        for seed in range(args.motions):
            rng = np.random.default_rng(seed)
            M = np.eye(4)
            M[:3, :3] = Rotation.random(random_state=seed).as_matrix()
            d = rng.normal(size=3)
            M[:3, 3] = d / np.linalg.norm(d) * rng.uniform(0.5, 5.0)
            src = a.xyz[half] @ M[:3, :3].T + M[:3, 3]
            t0 = time.perf_counter()
            r = register_with_instances(
                src, a.xyz, ids_half, a.instance_ids, pairs, method=method, seed=seed
            )
            times.append(time.perf_counter() - t0)
            rre.append(rre_deg(r.transformation, np.linalg.inv(M)))
            rte.append(rte_m(r.transformation, np.linalg.inv(M)))
        rows.append(
            {
                "task": f"register half-scan {method}",
                "points": int(half.sum()),
                "seconds": round(float(np.median(times)), 3),
                "rre_deg": round(float(np.median(rre)), 3),
                "rte_m": round(float(np.median(rte)), 4),
            }
        )
    b = scans["scene0000_01"]
    t0 = time.perf_counter()
    r = register(b.xyz, a.xyz, "fpfh")
    rows.append(
        {
            "task": "register scene0000_01 -> _00 fpfh",
            "points": len(b.xyz),
            "seconds": round(time.perf_counter() - t0, 3),
            "rre_deg": f"fitness {r.fitness:.3f}",
            "rte_m": "",
        }
    )
    save("geometry", rows, "python bench/bench_geometry.py " + " ".join(sys.argv[1:]))


if __name__ == "__main__":
    main()
