"""Downstream point-cloud registration guided by matched instances. P: points, M/N.

`python -m sga.register --data DIR --baseline vlm_bert --out OUT` runs the paper's
downstream registration (appendix "Downstream Task: Point Cloud Registration") on a
dataset written by `python -m sga.build`: for every pair of the pair pickles, the
instance correspondences of each *correspondence source* (ground truth, always; a
zero-shot baseline of :mod:`sga.models.baselines`; a checkpoint through
:class:`sga.aligner.Aligner`) guide :func:`sga.geometry.register_with_instances`
(`one2one_fpfh`, `cropped_fpfh`); the global methods (`points`, `fpfh`) ignore
correspondences and run once per pair. Each estimate is scored against the
ground-truth source-to-target transform by RRE/RTE and the success rates at
(0.5 m, 5 deg), (1 m, 10 deg), (2 m, 15 deg); `registration.md` holds one table
per group in the paper's layout and `registration.json` every number.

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
import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sga.data.errors import DataError
from sga.data.scene_graph import KNN_K, KNN_MAX_DIST
from sga.geometry.registration import INSTANCE_METHODS, SUCCESS_THRESHOLDS
from sga.geometry.rigid import apply
from sga.metrics.matching import matching_metrics_per_sample

GROUPS = ("self", "cross", "subscan")
GLOBAL_METHODS = ("points", "fpfh")
GT_SOURCE = "gt"
GLOBAL_SOURCE = "global"
METHOD_LABELS = {
    "points": "Global Points",
    "fpfh": "Global FPFH",
    "one2one_fpfh": "One2One FPFH",
    "cropped_fpfh": "Cropped FPFH",
}
GROUP_TITLES = {
    "self": "F2S self scan (frame -> its scan)",
    "cross": "F2S cross scan (frame -> the other scan)",
    "subscan": "S2S (scan -> scan)",
}

#: a correspondence source: pair -> matches0 `[M]` (index into graph 1, -1 = none).
Source = Callable[["RegistrationPair"], np.ndarray]


@dataclass
class Cloud:
    """Instance point cloud of one graph: points `[P, 3]`, node id per point `[P]`."""

    xyz: np.ndarray
    instance_ids: np.ndarray
    ids: list[str]
    names: list[str]


@dataclass
class RegistrationPair:
    """One pair of a built dataset with what registration needs.

    Attributes:
        group: `self`, `cross` or `subscan`.
        index: sample index in its pickle.
        name: `<group>/<pickle stem>/<index>`.
        frame_id: frame id ("" for a scan source).
        scene0: scene of graph 0 (`frame_scene`).
        scene1: scene of graph 1 (`scene_graph_id`).
        source: cloud of graph 0 (perturbed when `perturbation` is not identity).
        target: cloud of graph 1.
        T_gt: `[4, 4]` ground truth, maps source points onto the target.
        perturbation: `[4, 4]` random motion applied to the source cloud.
        sample: the pickle's arrays (`keypoints0`, `descriptors0`, ...,
            `matches0` `[M]`).
        scale: metres per normalised unit (`meta_data.json`).
    """

    group: str
    index: int
    name: str
    frame_id: str
    scene0: str
    scene1: str
    source: Cloud
    target: Cloud
    T_gt: np.ndarray
    perturbation: np.ndarray
    sample: dict[str, np.ndarray]
    scale: float

    @property
    def matches0(self) -> np.ndarray:
        """Ground-truth matches `[M]` (int64, -1 = none)."""
        return self.sample["matches0"]

    def graph_pair(self, k: int = KNN_K, max_dist: float | None = KNN_MAX_DIST) -> Any:
        """The :class:`sga.data.pair.GraphPair` the DataModule would build (metres)."""
        from sga.data.interop import to_graph_pair

        return to_graph_pair(*self.scene_graphs(), self.matches0, k, max_dist)

    def scene_graphs(self) -> tuple[Any, Any]:
        """Both graphs as :class:`~sga.data.SceneGraph` (pickle features, metres)."""
        from sga.data.scene_graph import SceneGraph

        s, out = self.sample, []
        for side, c in (("0", self.source), ("1", self.target)):
            out.append(
                SceneGraph(
                    ids=c.ids,
                    names=c.names,
                    pos=s[f"keypoints{side}"].astype(np.float64) * self.scale,
                    vl=s[f"descriptors{side}"],
                    text=s[f"text_embedding{side}"],
                    size=s[f"bbox{side}"].astype(np.float64) * self.scale,
                )
            )
        return out[0], out[1]


# ---------------------------------------------------------------------------
# loading


def random_rigid(
    rng: np.random.Generator, max_rotation_deg: float, max_m: float
) -> np.ndarray:
    """Random rigid `[4, 4]`: rotation <= max_rotation_deg, translation <= max_m."""
    from scipy.spatial.transform import Rotation

    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.uniform(0.0, max_rotation_deg))
    d = rng.normal(size=3)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(axis * angle).as_matrix()
    T[:3, 3] = d / np.linalg.norm(d) * rng.uniform(0.0, max_m)
    return T


def load_cloud(folder: Path) -> Cloud:
    """Topology map node order + `instance_clouds.npz` of a scan or frame folder."""
    from sga.data.io import read_topology_map

    g = read_topology_map(folder / "topology_map.json")
    path = folder / "instance_clouds.npz"
    try:
        z = np.load(path)
    except OSError as e:
        raise DataError(f"cannot read instance clouds ({e})", path=path) from None
    with z:
        missing = [i for i in g.ids if i not in z.files]
        if missing:
            raise DataError(
                f"no points for node ids {missing[:5]}", path=path, field=missing[0]
            )
        parts = [np.asarray(z[i], dtype=np.float64).reshape(-1, 3) for i in g.ids]
    xyz = np.concatenate(parts) if parts else np.zeros((0, 3))
    ins = np.repeat(np.array(g.ids, dtype=object), [len(p) for p in parts])
    return Cloud(xyz, ins.astype(str), list(g.ids), list(g.names))


def _to_00(root: Path, scene: str) -> np.ndarray:
    """Transform of scan `scene` onto the `_00` scan of its room `[4, 4]`."""
    p = root / "scans" / scene / "transformation.npy"
    if p.is_file():
        T = np.load(p).astype(np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise DataError("expected a finite 4x4", path=p)
        return T
    if scene.endswith("_00"):
        return np.eye(4)
    raise DataError("no transformation.npy: no ground truth to its _00 scan", path=p)


def load_pairs(
    data: str | Path,
    split: str | None = None,
    groups: Sequence[str] = GROUPS,
    max_pairs: int | None = None,
    *,
    perturb: str = "s2s",
    max_rotation_deg: float = 180.0,
    max_translation_m: float = 5.0,
    seed: int = 0,
) -> tuple[list[RegistrationPair], list[dict]]:
    """Pairs of a `python -m sga.build` output with clouds and ground truth.

    Args:
        data: the build output root (`pkl/`, `scans/`, `frames/`, `meta_data/`).
        split: `training`/`validation`/`test` as the DataModule splits the pickles;
            None = every split.
        groups: which pair groups to load.
        max_pairs: at most this many pairs per group (the first ones, in file
            and sample order); None = all.
        perturb: `s2s` (move scan sources), `all` (every source) or `none`.
        max_rotation_deg: largest random rotation (degrees).
        max_translation_m: largest random translation (metres).
        seed: seed of the random motions (one stream per pair name).

    Returns:
        (pairs, skipped pairs as dicts with `name` and `reason`).
    """
    from sga.data.datamodule import discover
    from sga.data.io import check_sample, load_scannet_sg_pickle, read_meta_data

    if perturb not in ("none", "s2s", "all"):
        raise ValueError(f"perturb {perturb!r}, expected none, s2s or all")
    root = Path(data)
    scale = float(read_meta_data(root)["scale"])
    found = discover(root)
    splits = [split] if split else list(found)
    if split is not None and split not in found:
        raise ValueError(f"split {split!r}, expected one of {list(found)}")
    files = [f for s in splits for f in found[s] if f.group in groups]
    clouds: dict[Path, Cloud] = {}
    pairs: list[RegistrationPair] = []
    skipped: list[dict] = []
    count = dict.fromkeys(groups, 0)

    def cloud(folder: Path) -> Cloud:
        if folder not in clouds:
            clouds[folder] = load_cloud(folder)
        return clouds[folder]

    for src in files:
        samples = load_scannet_sg_pickle(src.path)
        for i, s in enumerate(samples):
            if max_pairs is not None and count[src.group] >= max_pairs:
                break
            name = f"{src.group}/{src.path.stem}/{i}"
            try:
                arr = check_sample(s, src.path, i)
                fid = str(s.get("frame_id", ""))
                sc0, sc1 = str(s.get("frame_scene", "")), str(s.get("scene_graph_id"))
                fdir = root / "frames" / sc0 / fid
                is_frame = bool(fid)
                if is_frame and not fdir.is_dir():
                    raise DataError(
                        "frame folder missing (built by an older sga.build?)",
                        path=fdir,
                    )
                c0 = cloud(fdir if is_frame else root / "scans" / sc0)
                c1 = cloud(root / "scans" / sc1)
                for side, c in (("0", c0), ("1", c1)):
                    if len(c.ids) != len(arr[f"keypoints{side}"]):
                        raise DataError(
                            f"{len(c.ids)} nodes in the topology map, "
                            f"{len(arr[f'keypoints{side}'])} in the pickle",
                            path=src.path,
                            sample=i,
                            field=f"keypoints{side}",
                        )
                if sc0.rsplit("_", 1)[0] != sc1.rsplit("_", 1)[0]:
                    raise DataError("graphs of different rooms: no ground truth")
                T = np.linalg.inv(_to_00(root, sc1)) @ _to_00(root, sc0)
                if is_frame:
                    T = T @ np.load(fdir / "cam_to_world.npy").astype(np.float64)
                P = np.eye(4)
                if perturb == "all" or (perturb == "s2s" and not is_frame):
                    rng = np.random.default_rng([seed, zlib.crc32(name.encode())])
                    P = random_rigid(rng, max_rotation_deg, max_translation_m)
                    c0 = Cloud(
                        apply(P, c0.xyz),
                        c0.instance_ids,
                        c0.ids,
                        c0.names,
                    )
            except DataError as e:
                skipped.append({"name": name, "reason": str(e)})
                continue
            pairs.append(
                RegistrationPair(
                    group=src.group,
                    index=i,
                    name=name,
                    frame_id=fid,
                    scene0=sc0,
                    scene1=sc1,
                    source=c0,
                    target=c1,
                    T_gt=T @ np.linalg.inv(P),
                    perturbation=P,
                    sample=arr | {"matches0": np.asarray(arr["matches0"], np.int64)},
                    scale=scale,
                )
            )
            count[src.group] += 1
    return pairs, skipped


# ---------------------------------------------------------------------------
# correspondence sources


def baseline_source(name: str, **params: Any) -> Source:
    """A zero-shot baseline (`vlm`, `bert`, `vlm_bert`, `roman`) as a source."""
    from sga.data.pair import collate, dense_batch
    from sga.models.baselines import BASELINES, run_baseline

    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}; choose from {BASELINES}")

    def run(pair: RegistrationPair) -> np.ndarray:
        dense = dense_batch(collate([pair.graph_pair()]))
        return run_baseline(name, dense, **params)[0].numpy().astype(np.int64)

    return run


def checkpoint_source(
    path: str | Path, allocator: str = "mcf", **params: Any
) -> Source:
    """A checkpoint of `sga.fit` (via :meth:`sga.aligner.Aligner.load`) as a source."""
    from sga.aligner import Aligner

    aligner = Aligner.load(path)

    def run(pair: RegistrationPair) -> np.ndarray:
        g0, g1 = pair.scene_graphs()
        out = aligner.match(g0, g1, allocator=allocator, **params)
        return out["matches0"].numpy().astype(np.int64)

    return run


def instance_pairs(
    matches0: np.ndarray, ids0: Sequence[str], ids1: Sequence[str]
) -> list[tuple[str, str]]:
    """Matched node indices `[M]` -> (source id, target id) instance pairs."""
    m = np.asarray(matches0).reshape(-1)
    return [(ids0[i], ids1[int(j)]) for i, j in enumerate(m) if j >= 0]


def matching_quality(pred0: np.ndarray, gt0: np.ndarray) -> dict[str, float]:
    """Precision and recall of predicted matches `[M]` against the ground truth.

    The definitions of :mod:`sga.metrics` (precision; recall as ``recall_strict``
    = TP / matched ground truth), empty denominators included (they count 1).
    """
    m = matching_metrics_per_sample(
        torch.as_tensor(np.asarray(pred0, dtype=np.int64))[None],
        torch.as_tensor(np.asarray(gt0, dtype=np.int64))[None],
    )
    return {
        "precision": float(m["precision"][0]),
        "recall": float(m["recall_strict"][0]),
        "predicted": int((np.asarray(pred0) >= 0).sum()),
        "correct": int(m["tp"][0]),
    }


# ---------------------------------------------------------------------------
# running


def run(
    pairs: Sequence[RegistrationPair],
    sources: dict[str, Source],
    methods: Sequence[str] = INSTANCE_METHODS,
    voxel: float = 0.05,
    seed: int = 0,
    **reg_params: Any,
) -> list[dict]:
    """Register every pair with every (source, method); one record per run.

    Args:
        pairs: from :func:`load_pairs`.
        sources: name -> source; the ground truth (`"gt"`) is added first.
        methods: registration methods; global ones run once per pair (source
            `"global"`).
        voxel: registration voxel (metres).
        seed: RANSAC seed.
        reg_params: more keyword arguments of `register_with_instances`.

    Returns:
        Records with `pair`, `group`, `source`, `method`, `rre_deg`, `rte_m`,
        `time_s`, `fitness`, `instance_pairs`, `failed` (None or the reason),
        `T_est`; matching records (`method` = None) carry `precision`/`recall`.
    """
    from sga.geometry.registration import register_with_instances, rre_deg, rte_m

    bad = [m for m in methods if m not in INSTANCE_METHODS]
    if bad:
        raise ValueError(f"methods {bad}, expected some of {INSTANCE_METHODS}")
    srcs: dict[str, Source | None] = {GT_SOURCE: None, **sources}
    records: list[dict] = []
    for pair in pairs:
        base = {"pair": pair.name, "group": pair.group}
        for sname, fn in srcs.items():
            t0 = time.perf_counter()
            pred = pair.matches0 if fn is None else np.asarray(fn(pair), np.int64)
            rec = {**base, "source": sname, "method": None}
            rec |= matching_quality(pred, pair.matches0)
            records.append(rec | {"time_s": time.perf_counter() - t0})
            prs = instance_pairs(pred, pair.source.ids, pair.target.ids)
            for meth in methods:
                if meth in GLOBAL_METHODS and sname != GT_SOURCE:
                    continue  # correspondences unused: once per pair
                rec = {
                    **base,
                    "source": GLOBAL_SOURCE if meth in GLOBAL_METHODS else sname,
                    "method": meth,
                    "instance_pairs": len(prs),
                }
                t0 = time.perf_counter()
                try:
                    r = register_with_instances(
                        pair.source.xyz,
                        pair.target.xyz,
                        pair.source.instance_ids,
                        pair.target.instance_ids,
                        prs,
                        meth,
                        voxel,
                        seed=seed,
                        **reg_params,
                    )
                except (DataError, RuntimeError) as e:
                    records.append(
                        rec
                        | {
                            "failed": str(e),
                            "time_s": time.perf_counter() - t0,
                            "rre_deg": None,
                            "rte_m": None,
                            "fitness": None,
                            "T_est": None,
                        }
                    )
                    continue
                T = r.transformation
                records.append(
                    rec
                    | {
                        "failed": r.info.get("reason"),
                        "time_s": r.time_s,
                        "rre_deg": rre_deg(T, pair.T_gt),
                        "rte_m": rte_m(T, pair.T_gt),
                        "fitness": r.fitness,
                        "T_est": T.tolist(),
                    }
                )
    return records


def row_label(source: str, method: str) -> str:
    """Table row name: `Global FPFH`, `GT pairs + Cropped FPFH`, `vlm_bert + ...`."""
    if source == GLOBAL_SOURCE:
        return METHOD_LABELS[method]
    name = "GT pairs" if source == GT_SOURCE else source
    return f"{name} + {METHOD_LABELS[method]}"


def summarize(records: Sequence[dict], pair_gt: dict[str, np.ndarray]) -> dict:
    """Per group: rows (source + method) of metrics, and matching quality per source.

    A failed run counts in the success rates' denominators but not in RRE/RTE,
    which average the successes (as :func:`registration_metrics` does).
    """
    from sga.geometry.registration import registration_metrics

    out: dict[str, dict] = {}
    present = {r["group"] for r in records}
    for g in [g for g in GROUPS if g in present] + sorted(present - set(GROUPS)):
        rows: dict[str, dict] = {}
        recs = [r for r in records if r["group"] == g]
        keys = dict.fromkeys((r["source"], r["method"]) for r in recs if r["method"])
        for src, meth in keys:
            rs = [r for r in recs if r["source"] == src and r["method"] == meth]
            ok = [r for r in rs if not r["failed"]]
            m = registration_metrics(
                [np.asarray(r["T_est"]) for r in ok],
                [pair_gt[r["pair"]] for r in ok],
                [r["time_s"] for r in rs],
            )
            for k in list(m):
                if k.startswith("sr@"):
                    m[k] = m[k] * len(ok) / len(rs) if rs else 0.0
            m.update(n=len(rs), failed=len(rs) - len(ok), source=src, method=meth)
            m["instance_pairs"] = float(np.mean([r["instance_pairs"] for r in rs]))
            rows[row_label(src, meth)] = m
        matching = {}
        for src in dict.fromkeys(r["source"] for r in recs if r["method"] is None):
            rs = [r for r in recs if r["source"] == src and r["method"] is None]
            matching[src] = {
                k: float(np.mean([r[k] for r in rs]))
                for k in ("precision", "recall", "predicted", "time_s")
            }
        out[g] = {
            "n_pairs": len({r["pair"] for r in recs}),
            "rows": rows,
            "matching": matching,
        }
    return out


def _fmt(x: float | None, digits: int) -> str:
    return "–" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def markdown(summary: dict) -> str:
    """The paper's tables, one per group; best of the non-GT rows in bold.

    Ground-truth rows (an upper bound) and rows whose every run failed are left
    out of the bolding (ground truth in italics); a success rate of 0 is never
    bold.
    """
    cols: list[tuple[str, str, int, bool]] = []  # key, header, digits, higher better
    for t, r in SUCCESS_THRESHOLDS:
        k = f"{t:g}m_{r:g}deg"
        cols += [
            (f"sr@{k}", f"SR↑ ≤{t:g}m,{r:g}°", 3, True),
            (f"rre@{k}", "RRE↓ (°)", 2, False),
            (f"rte@{k}", "RTE↓ (m)", 3, False),
        ]
    cols.append(("time_s", "Time↓ (s)", 2, False))
    lines: list[str] = []
    for g, s in summary.items():
        lines += [f"## {GROUP_TITLES.get(g, g)}: {s['n_pairs']} pairs", ""]
        head = ["Correspondence method"] + [c[1] for c in cols] + ["failed", "n"]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        rows = s["rows"]
        rank = [  # rows that never ran (all failed) win nothing, not even time
            k
            for k, v in rows.items()
            if v["source"] != GT_SOURCE and v["failed"] < v["n"]
        ]
        best = {}
        for key, _, _, hi in cols:
            vals = [rows[k][key] for k in rank if np.isfinite(rows[k].get(key, np.nan))]
            if vals and (not hi or max(vals) > 0):  # no bold for a zero rate
                best[key] = max(vals) if hi else min(vals)
        for label, v in rows.items():
            gt = v["source"] == GT_SOURCE
            cells = [f"*{label} (upper bound)*" if gt else label]
            for key, _, d, _ in cols:
                c = _fmt(v.get(key), d)
                if not gt and key in best and c == _fmt(best[key], d):
                    c = f"**{c}**"
                cells.append(c)
            cells += [str(v["failed"]), str(v["n"])]
            lines.append("| " + " | ".join(cells) + " |")
        lines += ["", "| Correspondences | precision | recall | pairs/sample |"]
        lines.append("|---|---|---|---|")
        for src, q in s["matching"].items():
            lines.append(
                f"| {'GT pairs' if src == GT_SOURCE else src} | "
                f"{q['precision']:.3f} | {q['recall']:.3f} | {q['predicted']:.1f} |"
            )
        lines.append("")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict:
    """Command-line entry point; returns the JSON document it writes."""
    from sga.data.io import atomic_write, write_json
    from sga.models.baselines import BASELINES

    p = argparse.ArgumentParser(
        prog="python -m sga.register",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--data", required=True, help="output root of python -m sga.build")
    p.add_argument("--out", required=True, help="folder for registration.md/.json")
    p.add_argument("--split", default=None, help="training/validation/test; all")
    p.add_argument("--groups", nargs="+", default=list(GROUPS), choices=GROUPS)
    p.add_argument("--max-pairs", type=int, default=None, help="per group")
    p.add_argument(
        "--methods", nargs="+", default=list(INSTANCE_METHODS), choices=INSTANCE_METHODS
    )
    p.add_argument("--ckpt", nargs="*", default=[], help="checkpoints of sga.fit")
    p.add_argument("--allocator", default="mcf", choices=("mcf", "mnn"))
    p.add_argument("--baseline", nargs="*", default=[], choices=BASELINES)
    p.add_argument("--threshold", type=float, default=None, help="baseline threshold")
    p.add_argument("--voxel", type=float, default=0.05)
    p.add_argument("--ransac-iterations", type=int, default=100_000)
    p.add_argument("--perturb", default="s2s", choices=("none", "s2s", "all"))
    p.add_argument("--max-rotation", type=float, default=180.0, help="degrees")
    p.add_argument("--max-translation", type=float, default=5.0, help="metres")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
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
    for c in a.ckpt:
        sources[f"{Path(c).stem} + {a.allocator.upper()}"] = checkpoint_source(
            c, a.allocator
        )
    records = run(
        pairs, sources, a.methods, a.voxel, a.seed, max_iteration=a.ransac_iterations
    )
    summary = summarize(records, {q.name: q.T_gt for q in pairs})
    doc = {
        "command": ["python", "-m", "sga.register", *(argv or [])],
        "data": str(a.data),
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
    md = markdown(summary)
    if skipped:
        md += f"\nSkipped pairs: {len(skipped)} (see registration.json).\n"
    with atomic_write(out / "registration.md", "w") as f:
        f.write(md)
    print(md)
    return doc


if __name__ == "__main__":
    main()
