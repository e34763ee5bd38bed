"""`sga.align` on partial rescans of the shared scan (sga.geometry.partial).

Each trial makes two partial views of `shared/data/scannet/scans/scene0000_00`
(a crop, objects seen from 1-3 viewpoints, 10 % dropped), moves view A by a random
rigid motion (any rotation, up to 5 m) and aligns them; 3 seeds x 20 trials.
Reported as mean and 95 % interval (2.5th-97.5th percentile over trials): F1 of
the matcher's own matches (`raw`) and of the verified ones, pose errors without
clouds, and the share of trials with the pose within 2 deg / 0.1 m; with
``--clouds`` the same with the views' point clouds refining the pose. With
``--second-scan``, view B is made from `scene0000_01` registered onto
`scene0000_00` and associated by IoU (:func:`sga.geometry.partial.second_scan`;
the ground truth is that registration and association). With ``--crop half`` or
``--crop quarter``, view A is a frame against a map: a crop of half (a quarter)
of the room, its objects partly seen, and view B the whole other scan; with
``--second-scan`` the trials alternate which of the two scans is cropped. The
pose is also counted within 5 deg / 0.3 m. Run:
``python bench/bench_partial.py [--seeds 3 --trials 20] [--ckpt CKPT] [--clouds]
[--second-scan] [--without-vl] [--crop half|quarter]``; the result file is named
after the options.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import save, shared_rescan_source  # noqa: E402
from sga.geometry.partial import rescan_pair  # noqa: E402
from sga.metrics.registration import rre_deg, rte_m  # noqa: E402
from sga.pipelines.align_graphs import align  # noqa: E402
from sga.pipelines.align_report import metrics  # noqa: E402

CROPS = {"half": 0.5, "quarter": 0.25}  # --crop: share of the room in view A


def interval(x: list[float]) -> str:
    """`mean [2.5 %, 97.5 %]` of finite values."""
    a = np.asarray(x, dtype=np.float64)
    a = a[np.isfinite(a)]
    if not len(a):
        return "–"
    lo, hi = np.percentile(a, [2.5, 97.5])
    return f"{a.mean():.3f} [{lo:.3f}, {hi:.3f}]"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--ckpt", default=None, help="a checkpoint of sga.fit")
    p.add_argument(
        "--clouds",
        action="store_true",
        help="also give the views' point clouds (no node ids: assigned by the "
        "boxes) and report the refined pose",
    )
    p.add_argument(
        "--without-vl",
        action="store_true",
        help="remove the visual features from both graphs (labels and boxes only)",
    )
    p.add_argument(
        "--second-scan",
        action="store_true",
        help="make view B from scene0000_01 (registered and associated)",
    )
    p.add_argument(
        "--crop",
        choices=sorted(CROPS),
        default=None,
        help="view A: this share of the room against all of view B (a map)",
    )
    a = p.parse_args(argv)
    source = shared_rescan_source(a.second_scan)
    if source is None:
        return 0
    scan, names, second = source
    aligner = None
    if a.ckpt:
        from sga.pipelines.aligner import Aligner

        aligner = Aligner.load(a.ckpt)
    rec: dict[str, list[float]] = {
        k: []
        for k in (
            *("raw", "verified", "rre", "rte", "ok", "ok5", "never_worse", "ms"),
            *("cloud_rre", "cloud_rte", "cloud_ok", "cloud_ok5", "overrules"),
        )
    }
    for seed in range(a.seeds):
        for trial in range(a.trials):
            pair = rescan_pair(
                scan.xyz, scan.instance_ids, names, seed, trial, second=second,
                crop=CROPS.get(a.crop), swap=second is not None and trial % 2 == 1,
            )  # fmt: skip
            if a.without_vl:
                pair.graph0.vl = pair.graph1.vl = None
            clouds = {}
            if a.clouds:
                clouds = {
                    "cloud0": (pair.points0, None),
                    "cloud1": (pair.points1, None),
                }
            t0 = time.perf_counter()
            r = align(pair.graph0, pair.graph1, aligner, **clouds)
            rec["ms"].append(1000 * (time.perf_counter() - t0))
            graph_T = r.transformation
            if a.clouds:
                cr = r.info["cloud_registration"]
                graph_T = cr["graph_transform_b_from_a"]
                graph_T = None if graph_T is None else np.asarray(graph_T)
                c_rre = rre_deg(r.transformation, pair.T_true)
                c_rte = rte_m(r.transformation, pair.T_true)
                rec["cloud_rre"].append(c_rre)
                rec["cloud_rte"].append(c_rte)
                rec["cloud_ok"].append(float(c_rre <= 2.0 and c_rte <= 0.1))
                rec["cloud_ok5"].append(float(c_rre <= 5.0 and c_rte <= 0.3))
                rec["overrules"].append(float(cr["overrules_matches"]))
            raw = metrics(r.model_matches0, pair.matches0)["f1"]
            ver = metrics(r.matches0, pair.matches0)["f1"]
            rre = rte = float("nan")
            if graph_T is not None:
                rre = rre_deg(graph_T, pair.T_true)
                rte = rte_m(graph_T, pair.T_true)
            rec["raw"].append(raw)
            rec["verified"].append(ver)
            rec["never_worse"].append(float(ver >= raw - 1e-9))
            rec["rre"].append(rre)
            rec["rte"].append(rte)
            rec["ok"].append(float(rre <= 2.0 and rte <= 0.1))
            rec["ok5"].append(float(rre <= 5.0 and rte <= 0.3))
    n = a.seeds * a.trials
    row = {
        "matcher": (
            f"zero-shot {'Bert' if a.without_vl else 'VLM+Bert'}"
            if aligner is None
            else str(a.ckpt)
        ),
        "views": "scene0000_00 / scene0000_01" if second else "scene0000_00 twice",
        "view A": f"{a.crop} of the room, view B all" if a.crop else "partial, partial",
        "features": "labels, boxes" if a.without_vl else "VL, labels, boxes",
        "trials": n,
        "raw F1": interval(rec["raw"]),
        "verified F1": interval(rec["verified"]),
        "verified >= raw": f"{int(sum(rec['never_worse']))}/{n}",
        "RRE (deg)": interval(rec["rre"]),
        "RTE (m)": interval(rec["rte"]),
        "pose within 2 deg / 0.1 m": f"{np.mean(rec['ok']):.2f}",
        "pose within 5 deg / 0.3 m": f"{np.mean(rec['ok5']):.2f}",
        "align ms": f"{np.median(rec['ms']):.0f}",
    }
    if a.clouds:
        row |= {
            "cloud RRE (deg)": interval(rec["cloud_rre"]),
            "cloud RTE (m)": interval(rec["cloud_rte"]),
            "pose with clouds within 2 deg / 0.1 m": f"{np.mean(rec['cloud_ok']):.2f}",
            "pose with clouds within 5 deg / 0.3 m": (
                f"{np.mean(rec['cloud_ok5']):.2f}"
            ),
            "cloud pose overrules the matches": f"{int(sum(rec['overrules']))}/{n}",
        }
    for k, v in row.items():
        print(f"{k}: {v}")
    cmd = "python bench/bench_partial.py " + " ".join(argv or sys.argv[1:])
    topic = "partial_rescans" + "".join(
        f"_{tag}"
        for tag, on in (
            ("second_scan", a.second_scan),
            (str(a.crop), a.crop),
            ("ckpt", a.ckpt),
            ("novl", a.without_vl),
            ("clouds", a.clouds),
        )
        if on
    )
    save(topic, [row], cmd.strip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
