"""Build a mini ScanNet-SG from ScanNet scans: `python -m sga.build --scans --out`.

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
points that `python -m sga.register` needs; the pickles are unchanged.
"""

from __future__ import annotations

import argparse
import csv
import json
import pickle
import re
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from sga.data.errors import DataError
from sga.data.io import pickle_name, released_side, write_topology_map
from sga.data.scene_graph import SceneGraph
from sga.geometry.association import associate_instances
from sga.geometry.frames import frame_graph, load_posed_frames
from sga.geometry.graph import graph_from_labelled_points
from sga.geometry.labels import instance_names
from sga.geometry.registration import evaluate_registration, register
from sga.geometry.scannet import load_scan

VL_DIM = 256
_SCENE = re.compile(r"scene(\d+)_(\d+)$")


def _scene_number(scene_id: str) -> tuple[int, int]:
    m = _SCENE.search(scene_id)
    if m is None:
        raise DataError("scan folder name must look like sceneXXXX_YY", path=scene_id)
    return int(m[1]), int(m[2])


def _side(g: SceneGraph, lo: np.ndarray, scale: float, s: str) -> dict:
    """One graph as the released pkl fields of side `s` ("0" or "1")."""
    n = len(g)
    text = g.text.numpy() if g.text is not None else np.zeros((n, 384), np.float32)
    vl = g.vl.numpy() if g.vl is not None else np.zeros((n, VL_DIM), np.float32)
    return released_side(g.pos.numpy(), vl, text, g.size.numpy(), lo, scale, s)


def pair_sample(
    g0: SceneGraph,
    g1: SceneGraph,
    matches0: np.ndarray,
    lo: np.ndarray,
    scale: float,
    frame_id: str,
    frame_scene: str,
    scene_graph_id: str,
    overlap_ratio: float | None = None,
) -> dict:
    """A pair in the released pkl layout (positions `(p - lo) / scale`)."""
    d = {**_side(g0, lo, scale, "0"), **_side(g1, lo, scale, "1")}
    d.update(
        matches0=np.asarray(matches0, dtype=np.int64).reshape(-1),
        frame_id=str(frame_id),
        frame_scene=str(frame_scene),
        scene_graph_id=str(scene_graph_id),
    )
    if overlap_ratio is not None:
        d["overlap_ratio"] = float(overlap_ratio)
    return d


def build(
    scans: str | Path,
    out: str | Path,
    infos: str | Path | None = None,
    *,
    split: str | None = None,
    voxel: float = 0.02,
    reg_voxel: float = 0.05,
    min_iou: float = 0.1,
    seed: int = 0,
) -> dict:
    """Build the dataset (see module docstring); returns the build report."""

    scans, out = Path(scans), Path(out)
    dirs = sorted(d for d in scans.iterdir() if d.is_dir() and _SCENE.search(d.name))
    if not dirs:
        raise DataError("no sceneXXXX_YY folders", path=str(scans))
    report: dict = {"scans": {}, "frames": {}, "pairs": {}, "skipped_frames": []}
    graphs: dict[str, SceneGraph] = {}
    data: dict[str, tuple] = {}
    for d in dirs:
        scan = load_scan(d)
        names = instance_names(scan.instance_ids, scan.sem_labels)
        g, clouds = graph_from_labelled_points(
            scan.xyz,
            scan.instance_ids,
            names,
            voxel=voxel,
            return_points=True,
            meta={"scene_id": scan.scene_id},
        )
        graphs[scan.scene_id] = g
        data[scan.scene_id] = (scan, names, clouds)
        sd = out / "scans" / scan.scene_id
        sd.mkdir(parents=True, exist_ok=True)
        write_topology_map(g, sd / "topology_map.json")
        np.savez_compressed(
            sd / "instance_clouds.npz",
            **{i: c.astype(np.float32) for i, c in clouds.items()},
        )
        report["scans"][scan.scene_id] = {
            "nodes": len(g),
            "edges": int(g.edge_index.shape[1]),
            "skipped": g.meta["skipped"],
        }
    # register each scan to the _00 scan of its scene, associate instances
    by_scene: dict[int, list[str]] = defaultdict(list)
    for sid in graphs:
        by_scene[_scene_number(sid)[0]].append(sid)
    assoc: dict[tuple[str, str], list[tuple[str, str, float]]] = {}
    for num, sids in by_scene.items():
        ref = f"scene{num:04d}_00"
        if ref not in graphs:
            continue
        for sid in sids:
            if sid == ref:
                continue
            scan, names, clouds = data[sid]
            rscan, rnames, rclouds = data[ref]
            r = register(scan.xyz, rscan.xyz, "fpfh", reg_voxel, seed=seed)
            ev = evaluate_registration(scan.xyz, rscan.xyz, r.transformation)
            pairs = associate_instances(
                clouds, rclouds, names, rnames, r.transformation, min_iou=min_iou
            )
            assoc[(sid, ref)] = pairs
            sd = out / "scans" / sid
            np.save(sd / "transformation.npy", r.transformation)
            with open(
                sd / "matched_instance_correspondence_to_00.csv", "w", newline=""
            ) as f:
                w = csv.writer(f)
                w.writerow(["instance_id", "instance_id_00", "iou"])
                w.writerows([(a, b, f"{iou:.4f}") for a, b, iou in pairs])
            report["scans"][sid]["registration_to_00"] = {
                "fitness": r.fitness,
                "inlier_rmse": r.inlier_rmse,
                "time_s": r.time_s,
                "quality": {str(k): v for k, v in ev.items()},
                "associated_instances": len(pairs),
            }
    # frame graphs
    frame_graphs: list[tuple[SceneGraph, np.ndarray, str]] = []
    if infos is not None and Path(infos).is_file():
        frames, bad = load_posed_frames(infos)
        report["skipped_frames"] += bad
        for fr in frames:
            if fr.scene_id not in graphs:
                report["skipped_frames"].append(
                    {
                        "scene_id": fr.scene_id,
                        "frame_id": fr.frame_id,
                        "reason": "scan not built",
                    }
                )
                continue
            scan, names, _ = data[fr.scene_id]
            fg, m, fclouds = frame_graph(
                scan.xyz, scan.instance_ids, names, fr, graphs[fr.scene_id], voxel=voxel
            )
            if len(fg) == 0:
                report["skipped_frames"].append(
                    {
                        "scene_id": fr.scene_id,
                        "frame_id": fr.frame_id,
                        "reason": "no visible instance",
                    }
                )
                continue
            fd = out / "frames" / fr.scene_id / fr.frame_id
            fd.mkdir(parents=True, exist_ok=True)
            write_topology_map(fg, fd / "topology_map.json")
            np.savez_compressed(
                fd / "instance_clouds.npz",
                **{str(i): c.astype(np.float32) for i, c in fclouds.items()},
            )
            np.save(fd / "cam_to_world.npy", fr.cam_to_world)
            frame_graphs.append((fg, m, fr.scene_id))
            report["frames"][f"{fr.scene_id}/{fr.frame_id}"] = len(fg)
    # normalisation: one scalar range over every graph written, 10 % margin
    allpos = np.concatenate(
        [g.pos.double().numpy() for g in graphs.values()]
        + [fg.pos.double().numpy() for fg, _, _ in frame_graphs]
    )
    lo, hi = allpos.min(0), allpos.max(0)
    scale = float((hi - lo).max()) * 1.2
    lo = (lo + hi) / 2 - scale / 2
    meta = {a: [float(lo[k]), float(lo[k] + scale)] for k, a in enumerate("xyz")}
    meta.update(feature_dim=VL_DIM, scale=scale)
    (out / "meta_data").mkdir(parents=True, exist_ok=True)
    (out / "meta_data" / "meta_data.json").write_text(json.dumps(meta, indent=2))
    samples: dict[tuple[str, int], list[dict]] = defaultdict(list)
    for fg, m, sid in frame_graphs:
        num = _scene_number(sid)[0]
        samples[("self", num)].append(
            pair_sample(fg, graphs[sid], m, lo, scale, fg.meta["frame_id"], sid, sid)
        )
        for (other, ref), pairs in assoc.items():
            if sid not in (other, ref):
                continue
            tgt = ref if sid == other else other
            # frame node (instance of sid) -> associated instance of tgt
            link = (
                {a: b for a, b, _ in pairs}
                if sid == other
                else {b: a for a, b, _ in pairs}
            )
            idx = {nid: j for j, nid in enumerate(graphs[tgt].ids)}
            mc = np.array([idx.get(link.get(i, ""), -1) for i in fg.ids], np.int64)
            samples[("cross", num)].append(
                pair_sample(
                    fg, graphs[tgt], mc, lo, scale, fg.meta["frame_id"], sid, tgt
                )
            )
    for (sid, ref), pairs in assoc.items():
        num = _scene_number(sid)[0]
        g0, g1 = graphs[sid], graphs[ref]
        idx = {nid: j for j, nid in enumerate(g1.ids)}
        link = {a: b for a, b, _ in pairs}
        m = np.array([idx.get(link.get(i, ""), -1) for i in g0.ids], np.int64)
        samples[("subscan", num)].append(
            pair_sample(
                g0,
                g1,
                m,
                lo,
                scale,
                "",
                sid,
                ref,
                overlap_ratio=float((m >= 0).mean()) if len(m) else 0.0,
            )
        )
    pkl_dir = out / "pkl" / split if split else out / "pkl"
    pkl_dir.mkdir(parents=True, exist_ok=True)
    for (kind, num), lst in sorted(samples.items()):
        with open(pkl_dir / pickle_name(kind, num, num), "wb") as f:
            pickle.dump(lst, f, protocol=4)
        report["pairs"][f"{kind}_{num}"] = len(lst)
    report["num_skipped_frames"] = len(report["skipped_frames"])
    (out / "build_report.json").write_text(json.dumps(report, indent=2))
    return report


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
    p.add_argument("--voxel", type=float, default=0.02)
    p.add_argument("--reg-voxel", type=float, default=0.05)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    infos = a.infos
    if infos is None:
        cand = Path(a.scans).parent / "posed_images" / "scannet_infos.pkl"
        infos = cand if cand.is_file() else None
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
