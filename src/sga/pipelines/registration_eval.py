"""Downstream point-cloud registration guided by matched instances (the library side
of ``python -m sga.evaluate_registration``). P: points, M/N: nodes of graph 0
(source) / 1 (target).

For every pair of a dataset written by ``python -m sga.build``
(:func:`load_pairs`), the instance correspondences of each *correspondence source*
(ground truth, always; a zero-shot baseline; a checkpoint) guide
:func:`sga.geometry.registration.register_with_instances` (:func:`run`); the global
methods ignore correspondences and run once per pair. :func:`summarize` scores each
(source, method) row against the ground truth; the tables are
:func:`sga.report.tables.registration_markdown`. The command's docstring
(:mod:`sga.evaluate_registration`) says where each pair's clouds and ground truth
come from. One file past 500 lines on purpose: one benchmark, its sources,
its perturbations and its table rows, which only make sense together.
"""

from __future__ import annotations

import time
import zipfile
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sga.data.cache import SourceFile
from sga.data.datamodule import discover
from sga.data.errors import DataError
from sga.data.io import (
    check_sample,
    load_scannet_sg_pickle,
    read_meta_data,
    read_topology_map,
)
from sga.data.pair import GraphPair, collate, dense_batch, to_graph_pair
from sga.data.safe_files import CLOUD_MAX_BYTES, open_regular, read_npy
from sga.data.scene_graph import KNN_K, KNN_MAX_DIST, SceneGraph
from sga.geometry.partial import RescanPair
from sga.geometry.registration import (
    GLOBAL_SOURCE,
    GT_SOURCE,
    INSTANCE_METHODS,
    METHOD_LABELS,
    VOXEL,
    register_with_instances,
)
from sga.geometry.registration import METHODS as GLOBAL_METHODS
from sga.geometry.rigid import apply, random_rigid
from sga.metrics.matching import matching_metrics_per_sample
from sga.metrics.registration import registration_metrics, rre_deg, rte_m
from sga.models.baselines import BASELINES, run_baseline
from sga.pipelines.aligner import Aligner

GROUPS = ("self", "cross", "subscan")
PERTURB_MODES = ("none", "s2s", "all")
MAX_ROTATION_DEG = 180.0  # largest random rotation of a perturbed source
MAX_TRANSLATION_M = 5.0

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
            `matches0` `[M]`); only `matches0` when `graphs` is given.
        scale: metres per normalised unit (`meta_data.json`).
        graphs: both graphs, for a pair not read from a pickle
            (:func:`rescan_registration_pair`); None = built from `sample`.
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
    graphs: tuple[SceneGraph, SceneGraph] | None = None

    @property
    def matches0(self) -> np.ndarray:
        """Ground-truth matches `[M]` (int64, -1 = none)."""
        return self.sample["matches0"]

    def graph_pair(
        self, k: int = KNN_K, max_dist: float | None = KNN_MAX_DIST
    ) -> GraphPair:
        """The :class:`sga.data.pair.GraphPair` the DataModule would build (metres)."""
        return to_graph_pair(*self.scene_graphs(), self.matches0, k, max_dist)

    def scene_graphs(self) -> tuple[SceneGraph, SceneGraph]:
        """Both graphs as :class:`~sga.data.SceneGraph` (pickle features, metres)."""
        if self.graphs is not None:
            return self.graphs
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


def rescan_registration_pair(pair: RescanPair, name: str) -> RegistrationPair:
    """Two partial rescans (:func:`sga.geometry.partial.rescan_pair`) as an S2S
    registration pair: subscans cut from a real scan by crops, viewpoints and
    dropouts, instead of a whole scan moved by a random motion.

    The source is view A's points in A's own frame, the target view B's; their
    instance ids are the graphs' node ids (objects not in a graph, such as walls
    and floor, keep ids no node has). `T_gt` is B<-A, `perturbation` the motion
    that moved A.
    """
    clouds = []
    for g, xyz, ids in (
        (pair.graph0, pair.points0, pair.ids0),
        (pair.graph1, pair.points1, pair.ids1),
    ):
        clouds.append(Cloud(xyz, np.asarray(ids).astype(str), list(g.ids), g.names))
    return RegistrationPair(
        group="subscan",
        index=0,
        name=name,
        frame_id="",
        scene0="",
        scene1="",
        source=clouds[0],
        target=clouds[1],
        T_gt=np.asarray(pair.T_true, dtype=np.float64),
        perturbation=np.linalg.inv(pair.T_true),
        sample={"matches0": np.asarray(pair.matches0, dtype=np.int64)},
        scale=1.0,
        graphs=(pair.graph0, pair.graph1),
    )


def subscan_pairs(
    scans: str | Path, trials: int, seed: int = 0
) -> list[RegistrationPair]:
    """`trials` S2S pairs of partial subscans cut from the scans of folder `scans`
    (array layout, :mod:`sga.geometry.scannet`), taken in turn, each by
    :func:`rescan_registration_pair`.

    Raises:
        DataError: `scans` holds no scan folder, or a scan is not one.
    """
    from sga.geometry.labels import instance_names
    from sga.geometry.partial import rescan_pair
    from sga.geometry.scannet import load_scan

    folders = sorted(p for p in Path(scans).glob("scene*_*") if p.is_dir())
    if not folders:
        raise DataError("no sceneXXXX_YY scan folder", path=scans)
    loaded = []
    for d in folders[: max(trials, 0)]:
        scan = load_scan(d)
        loaded.append(
            (d.name, scan, instance_names(scan.instance_ids, scan.sem_labels))
        )
    pairs = []
    for trial in range(trials):
        name, scan, names = loaded[trial % len(loaded)]
        rp = rescan_pair(scan.xyz, scan.instance_ids, names, seed, trial)
        pairs.append(rescan_registration_pair(rp, f"subscan/{name}/s{seed}/{trial}"))
    return pairs


# ---------------------------------------------------------------------------
# loading


def load_cloud(folder: Path) -> Cloud:
    """Topology map node order + `instance_clouds.npz` of a scan or frame folder."""
    g = read_topology_map(folder / "topology_map.json")
    path = folder / "instance_clouds.npz"
    with open_regular(path, CLOUD_MAX_BYTES, what="instance-cloud archive") as f:
        try:
            z = np.load(f, allow_pickle=False)
            missing = [i for i in g.ids if i not in z.files]
            if missing:
                raise DataError(
                    f"no points for node ids {missing[:5]}", path=path, field=missing[0]
                )
            parts = [np.asarray(z[i], dtype=np.float64).reshape(-1, 3) for i in g.ids]
        except (OSError, ValueError, EOFError, MemoryError, zipfile.BadZipFile) as e:
            if isinstance(e, DataError):
                raise
            raise DataError(
                f"cannot read instance clouds ({type(e).__name__}: {str(e)[:200]})",
                path=path,
            ) from None
    xyz = np.concatenate(parts) if parts else np.zeros((0, 3))
    ins = np.repeat(np.array(g.ids, dtype=object), [len(p) for p in parts])
    return Cloud(xyz, ins.astype(str), list(g.ids), list(g.names))


def _to_00(root: Path, scene: str) -> np.ndarray:
    """Transform of scan `scene` onto the `_00` scan of its room `[4, 4]`."""
    p = root / "scans" / scene / "transformation.npy"
    if p.is_file():
        T = read_npy(p, max_bytes=1 << 16).astype(np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise DataError("expected a finite 4x4", path=p)
        return T
    if scene.endswith("_00"):
        return np.eye(4)
    raise DataError("no transformation.npy: no ground truth to its _00 scan", path=p)


def _pair_files(
    root: Path, split: str | None, groups: Sequence[str]
) -> list[SourceFile]:
    """The pair pickles of `groups` in `split` (all splits when None)."""
    found = discover(root)
    if split is not None and split not in found:
        raise ValueError(f"split {split!r}, expected one of {list(found)}")
    splits = [split] if split else list(found)
    return [f for s in splits for f in found[s] if f.group in groups]


class _Clouds:
    """Instance clouds of the build output's scan and frame folders, read once."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self._cache: dict[Path, Cloud] = {}

    def __call__(self, folder: Path) -> Cloud:
        if folder not in self._cache:
            self._cache[folder] = load_cloud(folder)
        return self._cache[folder]

    def of_sample(self, s: dict, arr: dict, path: Path, index: int) -> tuple:
        """(frame id, scene0, scene1, frame folder or None, cloud0, cloud1)."""
        fid = str(s.get("frame_id", ""))
        sc0, sc1 = str(s.get("frame_scene", "")), str(s.get("scene_graph_id"))
        fdir = self.root / "frames" / sc0 / fid if fid else None
        if fdir is not None and not fdir.is_dir():
            raise DataError(
                "frame folder missing (built by an older sga.build?)", path=fdir
            )
        c0 = self(fdir if fdir is not None else self.root / "scans" / sc0)
        c1 = self(self.root / "scans" / sc1)
        for side, c in (("0", c0), ("1", c1)):
            if len(c.ids) != len(arr[f"keypoints{side}"]):
                raise DataError(
                    f"{len(c.ids)} nodes in the topology map, "
                    f"{len(arr[f'keypoints{side}'])} in the pickle",
                    path=path,
                    sample=index,
                    field=f"keypoints{side}",
                )
        return fid, sc0, sc1, fdir, c0, c1


def _ground_truth(root: Path, sc0: str, sc1: str, frame_dir: Path | None) -> np.ndarray:
    """`[4, 4]` source -> target: scan transforms to `_00`, then the camera pose."""
    if sc0.rsplit("_", 1)[0] != sc1.rsplit("_", 1)[0]:
        raise DataError("graphs of different rooms: no ground truth")
    T = np.linalg.inv(_to_00(root, sc1)) @ _to_00(root, sc0)
    if frame_dir is not None:
        T = T @ read_npy(frame_dir / "cam_to_world.npy", max_bytes=1 << 16).astype(
            np.float64
        )
    return T


def load_pairs(
    data: str | Path,
    split: str | None = None,
    groups: Sequence[str] = GROUPS,
    max_pairs: int | None = None,
    *,
    perturb: str = "s2s",
    max_rotation_deg: float = MAX_ROTATION_DEG,
    max_translation_m: float = MAX_TRANSLATION_M,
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
    if perturb not in PERTURB_MODES:
        raise ValueError(f"perturb {perturb!r}, expected one of {PERTURB_MODES}")
    root = Path(data)
    scale = float(read_meta_data(root)["scale"])
    clouds = _Clouds(root)
    pairs: list[RegistrationPair] = []
    skipped: list[dict] = []
    count = dict.fromkeys(groups, 0)
    for src in _pair_files(root, split, groups):
        for i, s in enumerate(load_scannet_sg_pickle(src.path)):
            if max_pairs is not None and count[src.group] >= max_pairs:
                break
            name = f"{src.group}/{src.path.stem}/{i}"
            try:
                arr = check_sample(s, src.path, i)
                fid, sc0, sc1, fdir, c0, c1 = clouds.of_sample(s, arr, src.path, i)
                T = _ground_truth(root, sc0, sc1, fdir)
            except DataError as e:
                skipped.append({"name": name, "reason": str(e)})
                continue
            P = np.eye(4)
            if perturb == "all" or (perturb == "s2s" and fdir is None):
                rng = np.random.default_rng([seed, zlib.crc32(name.encode())])
                P = random_rigid(rng, max_rotation_deg, max_translation_m)
                c0 = Cloud(apply(P, c0.xyz), c0.instance_ids, c0.ids, c0.names)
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
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}; choose from {BASELINES}")

    def run(pair: RegistrationPair) -> np.ndarray:
        dense = dense_batch(collate([pair.graph_pair()]))
        return run_baseline(name, dense, **params)[0].numpy().astype(np.int64)

    return run


def checkpoint_source(
    path: str | Path, allocator: str = "mcf", **params: Any
) -> Source:
    """A checkpoint of `sga.fit` (:meth:`~sga.pipelines.aligner.Aligner.load`) as a
    source."""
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
    = TP / matched ground truth), empty denominators included (they count 1: a
    pair with nothing to find and nothing predicted scores 1, ``empty="one"``, so
    that every registration row has a value).
    """
    m = matching_metrics_per_sample(
        torch.as_tensor(np.asarray(pred0, dtype=np.int64))[None],
        torch.as_tensor(np.asarray(gt0, dtype=np.int64))[None],
        empty="one",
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
    voxel: float = VOXEL,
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
