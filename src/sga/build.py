"""Build a mini ScanNet-SG from ScanNet scans: `python -m sga.build --scans --out`
(the library side: :mod:`sga.pipelines.dataset_from_scans`).

Input: scan folders in the array layout of `shared/data/scannet/scans`
(see :mod:`sga.geometry.scannet`), optionally posed frames in an
mmdetection3d-style `scannet_infos.pkl`. Output (ScanNet-SG layout)::

    OUT/scans/<scene>/topology_map.json           scene graph (sga.data.io format)
    OUT/scans/<scene>/instance_clouds.npz         cleaned points per node id [P, 3]
    OUT/scans/<scene>/transformation.npy          [4, 4] this scan -> scan _00
    OUT/scans/<scene>/matched_instance_correspondence_to_00.csv
    OUT/frames/<scene>/<frame>/topology_map.json  frame graph (camera frame)
    OUT/frames/<scene>/<frame>/instance_clouds.npz  visible points per node id
    OUT/frames/<scene>/<frame>/cam_to_world.npy   [4, 4] camera -> scan <scene>
    OUT/meta_data/meta_data.json                  x/y/z ranges (10 % margin)
    OUT/pkl[/<split>]/data_list_self_matching_<S>_<S>.pkl     F2S, same scan
    OUT/pkl[/<split>]/data_list_cross_matching_<S>_<S>.pkl    F2S, other scan
    OUT/pkl[/<split>]/data_list_subscan_matching_<S>_<S>.pkl  S2S, scan pairs
    OUT/build_report.json                          counts and documented skips

`<S>` is the ScanNet scene number. Scans of one scene are registered to its `_00`
scan (FPFH + RANSAC + ICP) and their instances associated by voxel 3D IoU + label.
The S2S pairs use whole scans as the "subscans" (no frame sequences are available
here). Without vision-language features, `descriptors` are zeros. The `frames/`
folder (not part of the released layout) gives the ground-truth poses and partial
points that `python -m sga.evaluate_registration` needs; the pickles are unchanged.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

from sga.data.errors import exit_on_data_error
from sga.geometry.instance_geometry import CLEAN_VOXEL
from sga.geometry.registration import VOXEL
from sga.pipelines.dataset_from_scans import build


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry point."""
    p = argparse.ArgumentParser(
        prog="python -m sga.build",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scans", required=True, help="folder of sceneXXXX_YY folders")
    p.add_argument("--out", required=True, help="output dataset root")
    p.add_argument(
        "--infos",
        default=None,
        help="scannet_infos.pkl with posed frames (default: "
        "SCANS/../posed_images/scannet_infos.pkl when present)",
    )
    p.add_argument(
        "--split",
        default=None,
        help="write pkl/<split>/ (training/validation/test) instead of pkl/",
    )
    p.add_argument("--voxel", type=float, default=CLEAN_VOXEL)
    p.add_argument("--reg-voxel", type=float, default=VOXEL)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    infos = a.infos
    if infos is None:
        cand = Path(a.scans).parent / "posed_images" / "scannet_infos.pkl"
        infos = cand if cand.is_file() else None
    with exit_on_data_error("sga.build"):
        rep = build(
            a.scans,
            a.out,
            infos,
            split=a.split,
            voxel=a.voxel,
            reg_voxel=a.reg_voxel,
            seed=a.seed,
        )
    print(
        json.dumps(
            {
                "scans": {k: v["nodes"] for k, v in rep["scans"].items()},
                "pairs": rep["pairs"],
                "num_skipped_frames": rep["num_skipped_frames"],
            }
        )
    )


if __name__ == "__main__":
    main()
