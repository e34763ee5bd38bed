"""Global registration backends side by side: FPFH + RANSAC vs KISS-Matcher,
each refined by open3d's point-to-point ICP or small_gicp's GICP (`--icp`;
`sga.geometry.registration.register`). Two cases, each under `--motions`
random rigid motions (any rotation, translation up to 5 m) of the source:
- half scan: the x < median half of scene0000_00 onto the whole scan (the
  ground truth is the motion);
- rescan: scene0000_01 onto scene0000_00, the truth being the motion composed
  with the FPFH registration of the unmoved scans (the project's reference).
Reported per case and method: success rate (RRE <= 2 deg and RTE <= 0.1 m, and
the paper's loosest 5 deg / 0.5 m), median RRE/RTE and median seconds per call.
Run: ``python bench/bench_registration.py [--motions 20] [--methods fpfh kiss]
[--icp open3d small_gicp]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import save  # noqa: E402
from sga.geometry.registration import (  # noqa: E402
    ICP_BACKENDS,
    register,
)
from sga.geometry.rigid import apply, random_motion  # noqa: E402
from sga.geometry.scannet import load_scan  # noqa: E402
from sga.metrics.registration import rre_deg, rte_m  # noqa: E402

SCANS = Path(__file__).resolve().parents[2] / "shared/data/scannet/scans"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--motions", type=int, default=20)
    p.add_argument("--methods", nargs="+", default=["fpfh", "kiss"])
    p.add_argument("--icp", nargs="+", default=["open3d"], choices=ICP_BACKENDS)
    a = p.parse_args(argv)
    for sid in ("scene0000_00", "scene0000_01"):
        if not (SCANS / sid).is_dir():
            print(f"skipped: {SCANS / sid} is missing (the shared ScanNet scans)")
            return 0
    s0 = load_scan(SCANS / "scene0000_00").xyz
    s1 = load_scan(SCANS / "scene0000_01").xyz
    ref = register(s1, s0, "fpfh").transformation  # scene0000_01 -> _00
    cases = {
        "half scan -> scene0000_00": (s0[s0[:, 0] < np.median(s0[:, 0])], np.eye(4)),
        "scene0000_01 -> scene0000_00": (s1, ref),
    }
    rows = []
    for case, (src, base) in cases.items():
        for method, icp in [(m, b) for m in a.methods for b in a.icp]:
            rng = np.random.default_rng(0)  # the same motions for every method
            rec: dict[str, list[float]] = {"rre": [], "rte": [], "s": []}
            for k in range(a.motions):
                M = random_motion(rng, 5.0)  # moves the source
                truth = base @ np.linalg.inv(M)  # moved source -> target
                t0 = time.perf_counter()
                r = register(apply(M, src), s0, method, seed=k, icp_backend=icp)
                rec["s"].append(time.perf_counter() - t0)
                rec["rre"].append(rre_deg(r.transformation, truth))
                rec["rte"].append(rte_m(r.transformation, truth))
            rre, rte = np.asarray(rec["rre"]), np.asarray(rec["rte"])
            rows.append(
                {
                    "case": case,
                    "method": method,
                    "ICP": icp,
                    "motions": a.motions,
                    "within 2 deg / 0.1 m": f"{np.mean((rre <= 2) & (rte <= 0.1)):.2f}",
                    "within 5 deg / 0.5 m": f"{np.mean((rre <= 5) & (rte <= 0.5)):.2f}",
                    "median RRE (deg)": round(float(np.median(rre)), 3),
                    "median RTE (m)": round(float(np.median(rte)), 4),
                    "median s/call": round(float(np.median(rec["s"])), 2),
                }
            )
            print(rows[-1], flush=True)
    save(
        "registration_backends" if a.icp == ["open3d"] else "registration_icp",
        rows,
        "python bench/bench_registration.py " + " ".join(argv or sys.argv[1:]),
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
