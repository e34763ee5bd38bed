"""S2S point-cloud registration between subscans of the shared scans (the paper's
Table 14, `tab:registration_results_s2s`).

Each trial cuts two subscans from `shared/data/scannet/scans/scene0000_00`
(:func:`sga.geometry.partial.rescan_pair`: a contiguous crop of the room each,
objects seen from 1-3 viewpoints, 10 % dropped; with ``--second-scan`` subscan B
comes from `scene0000_01`, registered onto `_00` and associated by IoU), moves
subscan A by a random rigid motion (any rotation, up to 5 m) and registers A
onto B with every method of :func:`sga.pipelines.registration_eval.run`: global
points and global FPFH (no correspondences), and one2one / cropped FPFH guided
by the ground-truth instance pairs and, with ``--ckpt``, by a checkpoint's
matches (and always by VLM+Bert CosSim). All followed by ICP. The table is the
paper's: success rate and mean RRE/RTE of the successes under its three
(RTE, RRE) thresholds, and seconds per call; also the subscans' overlap (share
of occupied 0.1 m voxels of one subscan that the other occupies, both ways,
and the voxel IoU), which the paper gives as 0.559 / 0.480 and mIoU 0.240.

Run: ``python bench/bench_s2s_registration.py [--seeds 1 --trials 20] [--ckpt
CKPT] [--second-scan]`` (about 30 s per trial on this 2-core Xeon).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import save, shared_rescan_source  # noqa: E402
from sga.geometry.partial import rescan_pair  # noqa: E402
from sga.geometry.rigid import apply  # noqa: E402
from sga.pipelines.registration_eval import (  # noqa: E402
    baseline_source,
    checkpoint_source,
    rescan_registration_pair,
    run,
    summarize,
)
from sga.report.tables import registration_markdown  # noqa: E402

OVERLAP_VOXEL = 0.1  # metres, as the paper's voxel mIoU


def voxel_overlap(a: np.ndarray, b: np.ndarray, voxel: float = OVERLAP_VOXEL):
    """(share of a's voxels in b, share of b's voxels in a, voxel IoU)."""
    va = {tuple(v) for v in np.floor(a / voxel).astype(np.int64).tolist()}
    vb = {tuple(v) for v in np.floor(b / voxel).astype(np.int64).tolist()}
    both = len(va & vb)
    return both / len(va), both / len(vb), both / len(va | vb)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--ckpt", default=None, help="a checkpoint of sga.fit")
    p.add_argument("--second-scan", action="store_true")
    a = p.parse_args(argv)
    source = shared_rescan_source(a.second_scan)
    if source is None:
        return 0
    scan, names, second = source
    pairs, overlap = [], []
    for seed in range(a.seeds):
        for trial in range(a.trials):
            rp = rescan_pair(
                scan.xyz, scan.instance_ids, names, seed, trial, second=second
            )
            pairs.append(rescan_registration_pair(rp, f"subscan/s{seed}/{trial}"))
            overlap.append(voxel_overlap(apply(rp.T_true, rp.points0), rp.points1))
    sources = {"VLM+Bert CosSim": baseline_source("vlm_bert")}
    if a.ckpt:
        sources["ours"] = checkpoint_source(a.ckpt)
    records = run(pairs, sources)
    summary = summarize(records, {q.name: q.T_gt for q in pairs})
    print(registration_markdown(summary))
    ov = np.asarray(overlap)
    print(
        f"subscan overlap A->B {ov[:, 0].mean():.3f}, B->A {ov[:, 1].mean():.3f}, "
        f"voxel IoU {ov[:, 2].mean():.3f} ({OVERLAP_VOXEL} m voxels)"
    )
    rows = []
    for label, r in summary["subscan"]["rows"].items():
        rows.append(
            {
                "method": label,
                **{
                    k: (None if v is None or v != v else round(float(v), 3))
                    for k, v in r.items()
                    if k.startswith(("sr@", "rre@", "rte@", "time_s"))
                },
                "failed": r["failed"],
                "n": r["n"],
            }
        )
    for src, m in summary["subscan"]["matching"].items():
        rows.append(
            {
                "method": f"matches of {src}",
                "value": f"precision {m['precision']:.3f}, recall {m['recall']:.3f}",
            }
        )
    rows.append(
        {
            "method": "subscan overlap (A->B / B->A / voxel IoU)",
            "value": f"{ov[:, 0].mean():.3f} / {ov[:, 1].mean():.3f} / "
            f"{ov[:, 2].mean():.3f}",
        }
    )
    tag = "s2s_registration" + ("_second_scan" if a.second_scan else "")
    opts = f"--seeds {a.seeds} --trials {a.trials}" + (
        f" --ckpt {a.ckpt}" if a.ckpt else ""
    )
    save(
        tag,
        rows,
        f"python bench/bench_s2s_registration.py {opts}"
        + (" --second-scan" if a.second_scan else ""),
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
