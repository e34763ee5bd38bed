"""Build a mini ScanNet-SG from ScanNet scans (the library side of
``python -m sga.build``; the layout it writes is in that command's docstring).

:func:`build` runs named steps: :func:`build_scans` (scene graph and cleaned
instance clouds per scan), :func:`register_to_00` (each scan onto its room's `_00`
scan, FPFH + RANSAC + ICP, instances associated by voxel 3D IoU + label),
:func:`build_frames` (a graph per posed frame), :func:`normalisation` (the
released `meta_data.json` range), :func:`pair_samples` (F2S self/cross and S2S
pairs in the released pickle layout) and :func:`write_pickles`. Every file is
written atomically (:func:`sga.data.durable.atomic_write`): an interrupted build leaves
no half-written file.
"""

from __future__ import annotations

import csv
import pickle
import re
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sga.data.durable import atomic_write
from sga.data.errors import DataError
from sga.data.io import (
    pickle_name,
    released_side,
    write_json,
    write_topology_map,
)
from sga.data.scene_graph import SceneGraph
from sga.data.text import TEXT_DIM
from sga.geometry.association import MIN_IOU, associate_instances
from sga.geometry.frames import frame_graph, load_posed_frames
from sga.geometry.graph_from_points import graph_from_labelled_points
from sga.geometry.instance_geometry import CLEAN_VOXEL
from sga.geometry.labels import instance_names
from sga.geometry.registration import VOXEL, evaluate_registration, register
from sga.geometry.scannet import Scan, load_scan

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
    text = g.text.numpy() if g.text is not None else np.zeros((n, TEXT_DIM), np.float32)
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


@dataclass
class BuiltScan:
    """A scan's graph with what the later steps need."""

    scan: Scan
    names: dict
    clouds: dict[str, np.ndarray]
    graph: SceneGraph


@dataclass
class Association:
    """Scan `scene` registered onto `ref` (its room's `_00` scan)."""

    scene: str
    ref: str
    pairs: list[tuple[str, str, float]]  # (instance of scene, instance of ref, IoU)


@dataclass
class BuiltFrame:
    """A frame graph, its ground-truth matches into its scan, its scan id."""

    graph: SceneGraph
    matches0: np.ndarray
    scene: str


@dataclass
class Report:
    """`build_report.json`: counts and documented skips."""

    scans: dict = field(default_factory=dict)
    frames: dict = field(default_factory=dict)
    pairs: dict = field(default_factory=dict)
    skipped_frames: list = field(default_factory=list)

    def as_dict(self) -> dict:
        return {
            "scans": self.scans,
            "frames": self.frames,
            "pairs": self.pairs,
            "skipped_frames": self.skipped_frames,
            "num_skipped_frames": len(self.skipped_frames),
        }


def _save_clouds(path: Path, clouds: dict) -> None:
    with atomic_write(path) as f:
        np.savez_compressed(
            f, **{str(i): c.astype(np.float32) for i, c in clouds.items()}
        )


def _save_array(path: Path, a: np.ndarray) -> None:
    with atomic_write(path) as f:
        np.save(f, a)


def build_scans(
    dirs: list[Path], out: Path, voxel: float, report: Report
) -> dict[str, BuiltScan]:
    """Scene graph + cleaned instance clouds of every scan folder, written out."""
    built: dict[str, BuiltScan] = {}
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
        built[scan.scene_id] = BuiltScan(scan, names, clouds, g)
        sd = out / "scans" / scan.scene_id
        write_topology_map(g, sd / "topology_map.json")
        _save_clouds(sd / "instance_clouds.npz", clouds)
        report.scans[scan.scene_id] = {
            "nodes": len(g),
            "edges": int(g.edge_index.shape[1]),
            "skipped": g.meta["skipped"],
        }
    return built


def register_to_00(
    built: dict[str, BuiltScan],
    out: Path,
    reg_voxel: float,
    min_iou: float,
    seed: int,
    report: Report,
) -> list[Association]:
    """Register each scan onto the `_00` scan of its room and associate instances."""
    by_scene: dict[int, list[str]] = defaultdict(list)
    for sid in built:
        by_scene[_scene_number(sid)[0]].append(sid)
    out_assoc: list[Association] = []
    for num, sids in by_scene.items():
        ref = f"scene{num:04d}_00"
        if ref not in built:
            continue
        r0 = built[ref]
        for sid in sids:
            if sid == ref:
                continue
            s0 = built[sid]
            r = register(s0.scan.xyz, r0.scan.xyz, "fpfh", reg_voxel, seed=seed)
            ev = evaluate_registration(s0.scan.xyz, r0.scan.xyz, r.transformation)
            pairs = associate_instances(
                s0.clouds,
                r0.clouds,
                s0.names,
                r0.names,
                r.transformation,
                min_iou=min_iou,
            )
            out_assoc.append(Association(sid, ref, pairs))
            sd = out / "scans" / sid
            _save_array(sd / "transformation.npy", r.transformation)
            with atomic_write(
                sd / "matched_instance_correspondence_to_00.csv", "w"
            ) as f:
                w = csv.writer(f)
                w.writerow(["instance_id", "instance_id_00", "iou"])
                w.writerows([(a, b, f"{iou:.4f}") for a, b, iou in pairs])
            report.scans[sid]["registration_to_00"] = {
                "fitness": r.fitness,
                "inlier_rmse": r.inlier_rmse,
                "time_s": r.time_s,
                "quality": {str(k): v for k, v in ev.items()},
                "associated_instances": len(pairs),
            }
    return out_assoc


def build_frames(
    built: dict[str, BuiltScan],
    infos: str | Path,
    out: Path,
    voxel: float,
    report: Report,
) -> list[BuiltFrame]:
    """A graph per posed frame of `infos` whose scan was built, written out."""
    frames, bad = load_posed_frames(infos)
    report.skipped_frames += bad
    out_frames: list[BuiltFrame] = []
    for fr in frames:
        skip = {"scene_id": fr.scene_id, "frame_id": fr.frame_id}
        if fr.scene_id not in built:
            report.skipped_frames.append(skip | {"reason": "scan not built"})
            continue
        b = built[fr.scene_id]
        fg, m, fclouds = frame_graph(
            b.scan.xyz, b.scan.instance_ids, b.names, fr, b.graph, voxel=voxel
        )
        if len(fg) == 0:
            report.skipped_frames.append(skip | {"reason": "no visible instance"})
            continue
        fd = out / "frames" / fr.scene_id / fr.frame_id
        write_topology_map(fg, fd / "topology_map.json")
        _save_clouds(fd / "instance_clouds.npz", fclouds)
        _save_array(fd / "cam_to_world.npy", fr.cam_to_world)
        out_frames.append(BuiltFrame(fg, m, fr.scene_id))
        report.frames[f"{fr.scene_id}/{fr.frame_id}"] = len(fg)
    return out_frames


def normalisation(graphs: list[SceneGraph]) -> tuple[np.ndarray, float]:
    """One cubic range over every graph written, 10 % margin: (lower corner, side)."""
    allpos = np.concatenate([g.pos.double().numpy() for g in graphs])
    lo, hi = allpos.min(0), allpos.max(0)
    scale = float((hi - lo).max()) * 1.2
    return (lo + hi) / 2 - scale / 2, scale


def _linked(g0: SceneGraph, g1: SceneGraph, link: dict[str, str]) -> np.ndarray:
    """matches0 `[M]` of g0 into g1 through an instance-id link."""
    idx = {nid: j for j, nid in enumerate(g1.ids)}
    return np.array([idx.get(link.get(i, ""), -1) for i in g0.ids], np.int64)


def pair_samples(
    built: dict[str, BuiltScan],
    assoc: list[Association],
    frames: list[BuiltFrame],
    lo: np.ndarray,
    scale: float,
) -> dict[tuple[str, int], list[dict]]:
    """Released pickle samples by (group, scene number): F2S self and cross, S2S."""
    samples: dict[tuple[str, int], list[dict]] = defaultdict(list)
    for f in frames:
        fg, sid = f.graph, f.scene
        num, fid = _scene_number(sid)[0], fg.meta["frame_id"]
        g1 = built[sid].graph
        samples[("self", num)].append(
            pair_sample(fg, g1, f.matches0, lo, scale, fid, sid, sid)
        )
        for a in assoc:
            if sid not in (a.scene, a.ref):
                continue
            # frame node (instance of sid) -> associated instance of the other scan
            if sid == a.scene:
                tgt, link = a.ref, {x: y for x, y, _ in a.pairs}
            else:
                tgt, link = a.scene, {y: x for x, y, _ in a.pairs}
            g1 = built[tgt].graph
            mc = _linked(fg, g1, link)
            samples[("cross", num)].append(
                pair_sample(fg, g1, mc, lo, scale, fid, sid, tgt)
            )
    for a in assoc:
        g0, g1 = built[a.scene].graph, built[a.ref].graph
        m = _linked(g0, g1, {x: y for x, y, _ in a.pairs})
        overlap = float((m >= 0).mean()) if len(m) else 0.0
        samples[("subscan", _scene_number(a.scene)[0])].append(
            pair_sample(g0, g1, m, lo, scale, "", a.scene, a.ref, overlap_ratio=overlap)
        )
    return samples


def write_pickles(
    samples: dict[tuple[str, int], list[dict]], pkl_dir: Path, report: Report
) -> None:
    """One released pickle per (group, scene number)."""
    for (kind, num), lst in sorted(samples.items()):
        with atomic_write(pkl_dir / pickle_name(kind, num, num)) as f:
            pickle.dump(lst, f, protocol=4)
        report.pairs[f"{kind}_{num}"] = len(lst)


def build(
    scans: str | Path,
    out: str | Path,
    infos: str | Path | None = None,
    *,
    split: str | None = None,
    voxel: float = CLEAN_VOXEL,
    reg_voxel: float = VOXEL,
    min_iou: float = MIN_IOU,
    seed: int = 0,
) -> dict:
    """Build the dataset (module docstring); returns the build report.

    Args:
        scans: folder of `sceneXXXX_YY` scan folders.
        out: output dataset root.
        infos: `scannet_infos.pkl` with posed frames; None = no frames.
        split: write `pkl/<split>/` instead of `pkl/`.
        voxel: voxel of the cleaned instance clouds (metres).
        reg_voxel: voxel of the scan-to-scan registration (metres).
        min_iou: smallest voxel IoU of an associated instance pair.
        seed: RANSAC seed.
    """
    scans, out = Path(scans), Path(out)
    dirs = sorted(d for d in scans.iterdir() if d.is_dir() and _SCENE.search(d.name))
    if not dirs:
        raise DataError("no sceneXXXX_YY folders", path=str(scans))
    report = Report()
    built = build_scans(dirs, out, voxel, report)
    assoc = register_to_00(built, out, reg_voxel, min_iou, seed, report)
    frames: list[BuiltFrame] = []
    if infos is not None and Path(infos).is_file():
        frames = build_frames(built, infos, out, voxel, report)
    lo, scale = normalisation(
        [b.graph for b in built.values()] + [f.graph for f in frames]
    )
    meta = {a: [float(lo[k]), float(lo[k] + scale)] for k, a in enumerate("xyz")}
    meta.update(feature_dim=VL_DIM, scale=scale)
    write_json(out / "meta_data" / "meta_data.json", meta, indent=2)
    samples = pair_samples(built, assoc, frames, lo, scale)
    write_pickles(samples, out / "pkl" / split if split else out / "pkl", report)
    return write_json(out / "build_report.json", report.as_dict(), indent=2)
