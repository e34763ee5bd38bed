"""`python -m sga.evaluate_registration`: downstream point-cloud registration
guided by matched instances (the library side:
:mod:`sga.pipelines.registration_eval`). P: points, M/N.

`python -m sga.evaluate_registration --data DIR --baseline vlm_bert --out OUT`
runs the paper's downstream registration (appendix "Downstream Task: Point Cloud
Registration") on a
dataset written by `python -m sga.build`: for every pair of the pair pickles, the
instance correspondences of each *correspondence source* (ground truth, always; a
zero-shot baseline of :mod:`sga.models.baselines`; a checkpoint through
:class:`~sga.pipelines.aligner.Aligner`) guide
:func:`~sga.geometry.registration.register_with_instances`
(`one2one_fpfh`, `cropped_fpfh`); the global methods (`points`, `fpfh`) ignore
correspondences and run once per pair. Each estimate is scored against the
ground-truth source-to-target transform by RRE/RTE and the success rates at
(0.5 m, 5 deg), (1 m, 10 deg), (2 m, 15 deg); `registration.md` holds one table
per group in the paper's layout and `registration.json` every number.

`--subscans-of SCANS --trials N` instead registers N pairs of partial subscans
cut from the real scans in SCANS
(:func:`~sga.pipelines.registration_eval.subscan_pairs`: crops, viewpoints and
dropouts of one scan, subscan A moved by a random motion),
the S2S table of the paper on real geometry where no subscan sequences exist.

Where each pair comes from (M: nodes of graph 0, the source; N: graph 1, target):
    graph 1                 OUT/scans/<scene_graph_id>/  (topology map + clouds)
    graph 0 of a frame      OUT/frames/<frame_scene>/<frame_id>/ (+ cam_to_world)
    graph 0 of a scan pair  OUT/scans/<frame_scene>/
    scan -> scan _00        OUT/scans/<scene>/transformation.npy (identity for _00)
Node order of the pickles is the order of the topology maps, so matched node
indices become instance ids and the clouds (`instance_clouds.npz`, one array per
node id) carry an instance id per point. The ground truth is
`T_gt = inv(T_00(scene1)) @ T_00(scene0) @ cam_to_world` (no camera pose for a scan
source); the scan-to-scan transforms are the build's FPFH + ICP estimates, the best
ground truth a mini ScanNet-SG has. Two scans of a ScanNet room are both
axis-aligned, so they nearly coincide already; by default (`--perturb s2s`) each
scan source cloud is moved by a seeded random rigid motion (rotation up to
`--max-rotation` degrees about a random axis, translation up to `--max-translation`
metres), folded into `T_gt`. Matching always sees the pickle's graphs unchanged.
Measured on the shared room: FPFH + RANSAC on a whole-room crop recovers small
motions, but after a rotation of ~140 deg it failed for 2 of 3 seeds even with
ground-truth pairs (`one2one_fpfh` succeeded), so the seed matters on one pair.

A method that cannot run (no predicted pair with points, too few points in a crop)
is counted as a failure of that pair (`failed` column), never a crash, and never
falls back to a global method.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from sga.data.durable import atomic_write
from sga.data.errors import exit_on_data_error
from sga.data.io import write_json
from sga.geometry.registration import (
    GT_SOURCE,
    INSTANCE_METHODS,
    RANSAC_MAX_ITERATION,
    VOXEL,
)
from sga.models.baselines import BASELINES
from sga.pipelines.registration_eval import (
    GROUPS,
    MAX_ROTATION_DEG,
    MAX_TRANSLATION_M,
    PERTURB_MODES,
    Source,
    baseline_source,
    checkpoint_source,
    load_pairs,
    run,
    subscan_pairs,
    summarize,
)
from sga.report.tables import registration_markdown


def main(argv: Sequence[str] | None = None) -> dict:
    """Command-line entry point; returns the JSON document it writes."""
    p = argparse.ArgumentParser(
        prog="python -m sga.evaluate_registration",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", help="output root of python -m sga.build")
    src.add_argument(
        "--subscans-of",
        help="a folder of ScanNet scans (array layout): --trials S2S pairs of "
        "partial subscans cut from them (crops, viewpoints, dropouts), subscan A "
        "moved by a random motion, instead of a built dataset's pairs",
    )
    p.add_argument("--trials", type=int, default=20, help="pairs of --subscans-of")
    p.add_argument("--out", required=True, help="folder for registration.md/.json")
    p.add_argument("--split", default=None, help="training/validation/test; all")
    p.add_argument("--groups", nargs="+", default=list(GROUPS), choices=GROUPS)
    p.add_argument("--max-pairs", type=int, default=None, help="per group")
    p.add_argument(
        "--methods", nargs="+", default=list(INSTANCE_METHODS), choices=INSTANCE_METHODS
    )
    p.add_argument("--ckpt", nargs="*", default=[], help="checkpoints of sga.fit")
    p.add_argument(
        "--name",
        action="append",
        default=[],
        help="a method name per --ckpt, in order (default: the file's stem)",
    )
    p.add_argument("--allocator", default="mcf", choices=("mcf", "mnn"))
    p.add_argument("--baseline", nargs="*", default=[], choices=BASELINES)
    p.add_argument("--threshold", type=float, default=None, help="baseline threshold")
    p.add_argument("--voxel", type=float, default=VOXEL)
    p.add_argument("--ransac-iterations", type=int, default=RANSAC_MAX_ITERATION)
    p.add_argument("--perturb", default="s2s", choices=PERTURB_MODES)
    p.add_argument(
        "--max-rotation", type=float, default=MAX_ROTATION_DEG, help="degrees"
    )
    p.add_argument(
        "--max-translation", type=float, default=MAX_TRANSLATION_M, help="metres"
    )
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    if a.name and len(a.name) != len(a.ckpt):
        p.error(f"{len(a.name)} --name for {len(a.ckpt)} --ckpt")
    with exit_on_data_error("sga.evaluate_registration"):
        if a.subscans_of is not None:
            pairs, skipped = subscan_pairs(a.subscans_of, a.trials, a.seed), []
        else:
            pairs, skipped = load_pairs(
                a.data,
                a.split,
                a.groups,
                a.max_pairs,
                perturb=a.perturb,
                max_rotation_deg=a.max_rotation,
                max_translation_m=a.max_translation,
                seed=a.seed,
            )
    sources: dict[str, Source] = {}
    bparams = {} if a.threshold is None else {"threshold": a.threshold}
    for b in a.baseline:
        sources[b] = baseline_source(b, **bparams)
    with exit_on_data_error("sga.evaluate_registration"):
        for k, c in enumerate(a.ckpt):
            name = f"{a.name[k] if a.name else Path(c).stem} + {a.allocator.upper()}"
            sources[name] = checkpoint_source(c, a.allocator)
    records = run(
        pairs, sources, a.methods, a.voxel, a.seed, max_iteration=a.ransac_iterations
    )
    summary = summarize(records, {q.name: q.T_gt for q in pairs})
    doc = {
        "command": ["python", "-m", "sga.evaluate_registration", *(argv or [])],
        "data": str(a.data if a.data is not None else a.subscans_of),
        "split": a.split,
        "methods": a.methods,
        "sources": [GT_SOURCE, *sources],
        "voxel": a.voxel,
        "ransac_iterations": a.ransac_iterations,
        "perturb": {
            "mode": a.perturb,
            "max_rotation_deg": a.max_rotation,
            "max_translation_m": a.max_translation,
        },
        "seed": a.seed,
        "groups": summary,
        "pairs": [
            {
                "name": q.name,
                "frame_id": q.frame_id,
                "scene0": q.scene0,
                "scene1": q.scene1,
                "T_gt": q.T_gt.tolist(),
                "perturbation": q.perturbation.tolist(),
            }
            for q in pairs
        ],
        "records": records,
        "skipped": skipped,
        "num_skipped": len(skipped),
    }
    out = Path(a.out)
    doc = write_json(out / "registration.json", doc)
    md = registration_markdown(summary)
    if skipped:
        md += f"\nSkipped pairs: {len(skipped)} (see registration.json).\n"
    with atomic_write(out / "registration.md", "w") as f:
        f.write(md)
    print(md)
    return doc


if __name__ == "__main__":
    main()
