"""Synthetic ScanNet-SG (F2S self/cross/open-vocab, S2S), released or compact layout.

N: nodes of a graph, D: VL feature dim (256), Dt: text dim (384), L: label strings.

Usage::

    python -m sga.data.synth --out DIR --seed 0 [--preset default|paper|tiny]
        [--layout released|compact] [--workers N] [--scenes TRAIN VAL TEST]
        [--set key=value ...]

Phase 1 (parent) furnishes every room and lists every label text; SBERT embeds them
once; phase 2 renders each scene in a worker process (trajectories, visibility,
fused scan graphs, frames, subscans) and writes its files. The released layout
is the dataset's own (pair pickles that repeat the scan graph in every pair,
`scans/*/topology_map.json`); the compact layout writes the native shards
(:mod:`sga.data.cache`) directly: each graph once per file, features float16,
text as an index into a per-shard table, no pickles and no topology maps. Its
shards equal those that converting the released layout gives. Output bytes depend only
on (seed, preset, overrides), not on the number of workers; the dataset appears
under `out` only when complete (:func:`~sga.data.durable.replace_folder`, under
the folder's writer lock: a kill leaves the old dataset or the new one, and a
second run waits and then finds the dataset made).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import multiprocessing as mp
import os
import pickle
import sys
from pathlib import Path

import numpy as np

from sga.data.cache import write_compact_index, write_shard
from sga.data.durable import (
    atomic_write,
    is_complete,
    occupied,
    recover,
    remove_stale_temporaries,
    replace_folder,
    writer_lock,
)
from sga.data.io import (
    SPLITS,
    pickle_name,
    released_side,
    write_topology_map,
)
from sga.data.scene_graph import KNN_K, KNN_MAX_DIST, SceneGraph
from sga.data.synth.presets import (
    LAYOUTS,
    PRESET_LAYOUT,
    PRESETS,
    SynthConfig,
    make_config,
)
from sga.data.synth.render import VL_DIM, Features, Node, SceneRenderer, box_quat
from sga.data.synth.room import Room, load_vocabulary, make_room, scene_rng
from sga.data.text import embed_texts, write_table

GENERATOR_VERSION = 3  # bump when the output of a preset changes
OPEN_VOCAB_SCANS = "test_open_vocab"


def scan_id(index: int, scan: int) -> str:
    """ScanNet-style scan name, e.g. `scene0012_01`."""
    return f"scene{index:04d}_{scan:02d}"


def split_starts(cfg: SynthConfig) -> dict[str, int]:
    """First scene index of each split.

    Validation starts at scene 600 and test 100 scenes later, or later when the
    splits before them are bigger: the validation and test scenes do not depend
    on `n_train`, so a set generated with `n_train=0` (the calibration script)
    has the default's exact scenes. (The numbers do not follow ScanNet's split;
    the generator writes split folders, so no reader infers splits from them.)
    """
    val = max(600, cfg.n_train)
    return {"training": 0, "validation": val, "test": val + max(100, cfg.n_val)}


def make_rooms(cfg: SynthConfig, seed: int) -> list[Room]:
    """Phase 1: all rooms of the dataset (scene indices: :func:`split_starts`)."""
    rooms = []
    n_ov = cfg.n_test if cfg.n_open_vocab < 0 else min(cfg.n_open_vocab, cfg.n_test)
    starts = split_starts(cfg)
    for split, n in zip(SPLITS, (cfg.n_train, cfg.n_val, cfg.n_test), strict=True):
        for k in range(n):
            ov = split == "test" and k < n_ov
            rooms.append(make_room(starts[split] + k, split, seed, cfg, ov))
    return rooms


# the label table (sga.data.text.TABLE) holds every string these presets draw
# with these seeds: make demo, the tests, the calibration and the GPU recipe
TABLE_PRESETS = ("tiny", "default")
TABLE_SEEDS = (0, 1, 2)


def table_strings() -> set[str]:
    """Every label string of :data:`TABLE_PRESETS` x :data:`TABLE_SEEDS`, and
    every name of the vocabulary without attribute words (the labels of any
    room that is not open-vocabulary)."""
    vocab = load_vocabulary()
    out = set(vocab.names) | set(vocab.extra_names)
    for raw, family in zip(vocab.raw, vocab.family, strict=True):
        out |= set(raw) | set(family)
    for preset in TABLE_PRESETS:
        for seed in TABLE_SEEDS:
            for room in make_rooms(make_config(preset), seed):
                out |= room.strings()
    return out


def label_features(strings: list[str], seed: int, cfg: SynthConfig) -> Features:
    """SBERT text vectors and VL label prototypes for every label string.

    A prototype mixes a fixed random projection of the label's SBERT vector
    (weight `vl_label_text`: close labels get close VL features) with a random
    direction seeded by the label text itself (stable across workers and runs).
    """
    text = embed_texts(strings) if strings else np.zeros((0, 384), np.float32)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 99]))
    # real GroundingDINO features are low rank (about 10 effective dimensions):
    # every random direction below is drawn through this decaying spectrum
    q, _ = np.linalg.qr(rng.standard_normal((VL_DIM, VL_DIM)))
    basis = q * np.exp(-np.arange(VL_DIM) / (2 * cfg.vl_rank))  # [D, D]
    M = rng.standard_normal((VL_DIM, text.shape[1])) / np.sqrt(text.shape[1])
    glob = rng.standard_normal(VL_DIM)
    glob /= np.linalg.norm(glob)
    proj = (text.astype(np.float64) @ M.T) @ basis.T
    proj /= np.linalg.norm(proj, axis=1, keepdims=True).clip(1e-12)
    own = [_string_vector(s, seed) for s in strings]
    own_v = np.stack([o[0] for o in own]) @ basis.T if own else proj
    own_v /= np.linalg.norm(own_v, axis=1, keepdims=True)
    a = cfg.vl_label_text
    proto = a * proj + np.sqrt(max(1 - a * a, 0.0)) * own_v
    proto /= np.linalg.norm(proto, axis=1, keepdims=True)
    weight = cfg.vl_label * np.exp(
        cfg.vl_label_spread
        * np.array([o[1] for o in own], dtype=np.float64).reshape(-1)
    )
    return Features(
        {s: i for i, s in enumerate(strings)},
        text,
        proto * weight[:, None],
        glob,
        basis,
    )


def _string_vector(s: str, seed: int) -> tuple[np.ndarray, float]:
    """A random vector `[D]` and a standard normal number fixed by a string."""
    h = hashlib.sha256(s.encode()).digest()
    key = [int.from_bytes(h[i : i + 4], "little") for i in range(0, 16, 4)]
    r = np.random.default_rng(np.random.SeedSequence([seed, 98, *key]))
    return r.standard_normal(VL_DIM), float(r.standard_normal())


class _Writer:
    """Turns nodes into released-layout arrays and writes one scene's files."""

    def __init__(
        self,
        root: Path,
        cfg: SynthConfig,
        feats: Features,
        rng: np.random.Generator,
        layout: str = "released",
    ) -> None:
        self.root, self.cfg, self.feats, self.rng = root, cfg, feats, rng
        self.layout = layout
        self.lo, self.scale = _frame_range(cfg)
        self.written: list[tuple[str, str, str, str]] = []  # compact: the shards

    def arrays(self, nodes: list[Node], T: np.ndarray) -> dict[str, np.ndarray]:
        """Positions/boxes moved by the rigid `T` (room -> output frame)."""
        n = len(nodes)
        R, t = T[:3, :3], T[:3, 3]
        pos = np.array([R @ nd.center + t for nd in nodes]).reshape(n, 3)
        sizes, quats = [], []
        for nd in nodes:
            sz, q = box_quat(nd.size, R @ nd.rot)
            sizes.append(sz)
            quats.append(q)
        vl = np.array([nd.vl for nd in nodes]).reshape(n, VL_DIM)
        vl /= np.linalg.norm(vl, axis=1, keepdims=True)
        vl *= self.cfg.vl_norm * np.exp(0.01 * self.rng.standard_normal((n, 1)))
        text = self.feats.text[[self.feats.index[nd.label] for nd in nodes]]
        text = text.reshape(n, self.feats.text.shape[1])
        return {
            "pos": pos,
            "size": np.array(sizes).reshape(n, 3),
            "rot": np.array(quats).reshape(n, 4),
            "vl": vl,
            "text": text.astype(np.float32),
            "names": [nd.label for nd in nodes],
        }

    def side(self, a: dict[str, np.ndarray], k: str) -> dict[str, np.ndarray]:
        """The four per-graph arrays of a pair sample, suffix k."""
        out = released_side(
            a["pos"], a["vl"], a["text"], a["size"], self.lo, self.scale, k
        )
        kp = out[f"keypoints{k}"]
        if kp.size and (kp.min() < 0 or kp.max() > 1):
            raise RuntimeError("synthetic position outside the declared range")
        return out

    @staticmethod
    def scene_graph(a: dict[str, np.ndarray], ids: list[str]) -> SceneGraph:
        """The SceneGraph of :meth:`arrays`' output (no edges)."""
        return SceneGraph(
            ids=ids,
            names=a["names"],
            pos=a["pos"],
            vl=a["vl"],
            text=a["text"].astype(np.float64),
            size=a["size"],
            rot=a["rot"],
        )

    def topology_map(
        self, a: dict[str, np.ndarray], ids: list[str], path: Path
    ) -> None:
        """Write a scan graph as `topology_map.json` (released layout only)."""
        if self.layout != "released":
            return
        g = self.scene_graph(a, ids)
        g.knn_edges()
        write_topology_map(g, path)

    def pairs(
        self, samples: list[dict], split: str, kind: str, index: int, ov: bool
    ) -> None:
        """Write one scene's pairs of one kind (self, cross, subscan) of a split:
        pickles in the released layout, a shard in the compact one."""
        if self.layout == "released":
            folder = "pkl_open_vocab/test" if ov else f"pkl/{split}"
            self.pickles(samples, folder, kind, index)
            return
        task = "s2s" if kind == "subscan" else "f2s"
        group = "open_vocab" if ov else kind
        name = pickle_name(f"open_vocab_{kind}" if ov else kind, index, 0)[:-4]
        write_shard(
            samples,
            self.root / "shards" / split / name,
            self.scale,
            KNN_K,
            KNN_MAX_DIST,
            task,
            group,
            f"synthetic scene {index} ({group})",
            private=True,  # in the dataset's temporary folder
        )
        self.written.append((split, name, task, group))

    def pickles(
        self, samples: list[dict], folder: str, kind: str, index: int
    ) -> list[str]:
        """Write samples in chunks `data_list_<kind>_matching_<index>_<c>.pkl`."""
        names = []
        for c in range(0, len(samples), self.cfg.chunk):
            name = f"{folder}/{pickle_name(kind, index, c // self.cfg.chunk)}"
            with atomic_write(self.root / name) as f:
                pickle.dump(samples[c : c + self.cfg.chunk], f, protocol=4)
            names.append(name)
        return names


def _frame_range(cfg: SynthConfig) -> tuple[float, float]:
    """Lower bound and span (m) of the released normalised positions."""
    b = cfg.bound * 1.1
    return -b, 2 * b


def render_scene(
    room: Room,
    feats: Features,
    cfg: SynthConfig,
    seed: int,
    root: Path,
    layout: str = "released",
) -> dict:
    """Phase 2 for one scene: write its scan graphs and pairs under root.

    Returns:
        counts of written samples per group and, in the compact layout, the
        shards written as (split, name, task, group).
    """
    rnd = SceneRenderer(room, feats, cfg, seed)
    rng = scene_rng(seed, room.index, 4)
    wr = _Writer(root, cfg, feats, rng, layout)
    summary: dict = {"scene": room.index, "split": room.split, "counts": {}}

    for ov in [False, True] if room.open_vocab else [False]:
        n_self, n_cross = _f2s_group(rnd, room, cfg, wr, rng, ov)
        tag = "open_vocab_" if ov else ""
        summary["counts"][f"{tag}self"] = n_self
        summary["counts"][f"{tag}cross"] = n_cross

    subs = _subscans(rnd, room, cfg, rng)
    samples = []
    for (s0, a0, b0), (s1, a1, b1) in subs:
        mv = cfg.subscan_max_views
        n0 = rnd.map_nodes(s0, np.arange(a0, b0), False, fuse=False, max_views=mv)
        n1 = rnd.map_nodes(s1, np.arange(a1, b1), False, fuse=False, max_views=mv)
        n0 = [n0[i] for i in rng.permutation(len(n0))]
        n1 = [n1[i] for i in rng.permutation(len(n1))]
        idx1 = {nd.members[0]: k for k, nd in enumerate(n1)}
        m = np.array([idx1.get(nd.members[0], -1) for nd in n0], dtype=np.int64)
        ratio = float((m >= 0).sum() / min(len(n0), len(n1)))
        samples.append(
            {
                **wr.side(wr.arrays(n0, room.world_from_room[s0]), "0"),
                **wr.side(wr.arrays(n1, room.world_from_room[s1]), "1"),
                "matches0": m,
                "overlap_ratio": ratio,
                "subscan_id0": f"{a0 * 3}_{b0 * 3 - 1}",
                "subscan_id1": f"{a1 * 3}_{b1 * 3 - 1}",
                "frame_scene": scan_id(room.index, s0),
                "scene_graph_id": scan_id(room.index, s1),
            }
        )
    wr.pairs(samples, room.split, "subscan", room.index, False)
    summary["counts"]["subscan"] = len(samples)
    summary["shards"] = wr.written
    return summary


def _camera_from_room(rnd: SceneRenderer, s: int, t: int) -> np.ndarray:
    """4x4 room -> camera (OpenCV) of pose t of scan s."""
    R, cam = rnd.traj[s][0][t], rnd.traj[s][1][t]
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R.T, -R.T @ cam
    return T


def scene_graphs(
    room: Room, feats: Features, cfg: SynthConfig, seed: int, frames: int = 0
) -> list[tuple[SceneGraph, list[SceneGraph]]]:
    """The scan graphs of one room without writing anything: per scan, its fused
    map graph (as the dataset's `topology_map.json`, in the scan's frame) and up
    to `frames` frame graphs of that scan (camera frame, at least 2 nodes), for
    uses that need many rooms but no pair files (e.g. ``bench/bench_index.py``).
    Draws are seeded by (`seed`, room index), like :func:`render_scene`'s but
    not the same stream."""
    rnd = SceneRenderer(room, feats, cfg, seed)
    rng = scene_rng(seed, room.index, 5)
    wr = _Writer(Path("."), cfg, feats, rng)

    def graph(nodes: list[Node], T: np.ndarray) -> SceneGraph:
        return wr.scene_graph(wr.arrays(nodes, T), [str(i) for i in range(len(nodes))])

    out = []
    for s in range(room.num_scans):
        scan = graph(
            rnd.map_nodes(s, np.arange(cfg.traj_len), False, fuse=True),
            room.world_from_room[s],
        )
        views = []
        for t in rng.permutation(cfg.traj_len):
            if len(views) == frames:
                break
            nodes = rnd.frame_nodes(s, int(t), False)
            if len(nodes) < 2:
                continue
            views.append(graph(nodes, _camera_from_room(rnd, s, int(t))))
        out.append((scan, views))
    return out


def _f2s_group(
    rnd: SceneRenderer,
    room: Room,
    cfg: SynthConfig,
    wr: _Writer,
    rng: np.random.Generator,
    ov: bool,
) -> tuple[int, int]:
    """Scan graphs and self/cross F2S pairs of one scene (ScanNet or open labels)."""
    S, Tn, root = room.num_scans, cfg.traj_len, wr.root
    all_poses = np.arange(Tn)
    maps, node_of, arrays = [], [], []
    for s in range(S):
        nodes = rnd.map_nodes(s, all_poses, ov, fuse=True)
        nodes = [nodes[i] for i in rng.permutation(len(nodes))]
        idx = {o: k for k, nd in enumerate(nodes) for o in nd.members}
        a = wr.arrays(nodes, room.world_from_room[s])
        ids = [str(min(nd.members) + 1) for nd in nodes]
        folder = OPEN_VOCAB_SCANS if ov else room.split
        wr.topology_map(
            a,
            ids,
            root / folder / "scans" / scan_id(room.index, s) / "topology_map.json",
        )
        maps.append(nodes)
        node_of.append(idx)
        arrays.append(wr.side(a, "1"))
    frame_cache: dict[tuple[int, int], tuple[list[Node], dict]] = {}

    def frame(s: int, t: int) -> tuple[list[Node], dict]:
        if (s, t) not in frame_cache:
            nodes = rnd.frame_nodes(s, t, ov)
            nodes = [nodes[i] for i in rng.permutation(len(nodes))]
            T = _camera_from_room(rnd, s, t)
            frame_cache[s, t] = (nodes, wr.side(wr.arrays(nodes, T), "0"))
        return frame_cache[s, t]

    def pairs(s_frame: int, s_map: int, n: int) -> list[dict]:
        out = []
        for t in rng.permutation(Tn):
            if len(out) == n:
                break
            nodes, side0 = frame(s_frame, int(t))
            if len(nodes) < 2:
                continue
            m = np.array(
                [
                    node_of[s_map].get(nd.members[0], -1) if nd.members else -1
                    for nd in nodes
                ],
                dtype=np.int64,
            )
            if (m >= 0).sum() == 0:
                continue
            if s_frame != s_map and (m >= 0).mean() < cfg.cross_min_matched:
                continue  # a cross-scan frame mostly of changed or unmapped objects
            out.append(
                {
                    **side0,
                    **arrays[s_map],
                    "matches0": m,
                    "frame_id": str(int(t)),
                    "frame_scene": scan_id(room.index, s_frame),
                    "scene_graph_id": scan_id(room.index, s_map),
                }
            )
        return out

    self_s = [p for s in range(S) for p in pairs(s, s, cfg.frames_per_scan)]
    n_cross = max(cfg.frames_per_scan // max(S - 1, 1), 1)
    cross_s = [
        p for s in range(S) for s2 in range(S) if s2 != s for p in pairs(s, s2, n_cross)
    ]
    wr.pairs(self_s, room.split, "self", room.index, ov)
    wr.pairs(cross_s, room.split, "cross", room.index, ov)
    return len(self_s), len(cross_s)


def _subscans(
    rnd: SceneRenderer, room: Room, cfg: SynthConfig, rng: np.random.Generator
) -> list[tuple[tuple[int, int, int], ...]]:
    """Subscan pairs (scan, first pose, end pose), overlap ratios spread over (0, 1]."""
    Tn, out = cfg.traj_len, []
    for s0 in range(room.num_scans):
        for s1 in range(s0 + 1, room.num_scans):
            cands: list[list] = [[] for _ in range(5)]
            for _ in range(12 * cfg.subscans_per_pair):
                piece = []
                for s in (s0, s1):
                    L = int(round(rng.uniform(*cfg.piece) * Tn))
                    a = int(rng.integers(0, Tn - L + 1))
                    piece.append((s, a, a + L))
                seen = [
                    (rnd.det[s][a:b].sum(0) >= 2)
                    & room.states[s].present
                    & ~room.ov_only
                    for s, a, b in piece
                ]
                n0, n1 = seen[0].sum(), seen[1].sum()
                if min(n0, n1) < 3:
                    continue
                r = (seen[0] & seen[1]).sum() / min(n0, n1)
                if r <= 0:
                    continue
                cands[min(int(r * 5 - 1e-9), 4)].append(tuple(piece))
            got, k = [], 0
            while len(got) < cfg.subscans_per_pair and any(cands):
                b = cands[k % 5]
                if b:
                    got.append(b.pop(0))
                k += 1
            out += got
    return out


# ---------------------------------------------------------------------------
# parallel driver

_STATE: dict = {}


def _init_worker(
    feats: Features, cfg: SynthConfig, seed: int, root: str, layout: str
) -> None:
    _STATE.update(feats=feats, cfg=cfg, seed=seed, root=Path(root), layout=layout)


def _work(room: Room) -> dict:
    st = _STATE
    with _one_blas_thread():
        return render_scene(
            room, st["feats"], st["cfg"], st["seed"], st["root"], st["layout"]
        )


def _one_blas_thread() -> contextlib.AbstractContextManager:
    """Small matrix products: BLAS threads only contend (one core per scene)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional
        return contextlib.nullcontext()
    return threadpool_limits(1)


def _description(cfg: SynthConfig, seed: int, preset: str, layout: str) -> dict:
    desc = {
        "generator": "sga.data.synth",
        "version": GENERATOR_VERSION,
        "seed": seed,
        "preset": preset,
        "config": cfg.to_dict(),
    }
    if layout != "released":  # released sets made before layouts keep their marker
        desc["layout"] = layout
    return desc


def _same_dataset(marker: Path, desc: dict) -> bool:
    """Whether the generator marker at `marker` describes `desc` (unreadable: no)."""
    try:
        return json.loads(marker.read_text()) == desc
    except (OSError, ValueError):
        return False


def generate(
    out: str | os.PathLike,
    seed: int = 0,
    preset: str = "default",
    workers: int = 1,
    progress: bool = True,
    overwrite: bool = False,
    layout: str | None = None,
    **overrides: object,
) -> Path:
    """Generate a synthetic ScanNet-SG dataset.

    Args:
        out: dataset root to create. If it already holds the same dataset (same
            seed, preset and parameters) nothing is done.
        seed: dataset seed; per-scene seeds derive from (seed, scene index).
        preset: "tiny" (tests), "default" (~17k F2S training pairs, ~30 s on two
            cores) or "paper" (557k).
        workers: processes rendering scenes in parallel (bytes do not depend on it).
        progress: show a tqdm bar on stderr.
        overwrite: replace an existing different dataset at `out`.
        layout: "released" (the dataset's pickles and topology maps) or
            "compact" (native shards only; see the module docstring); None: the
            preset's (:data:`~sga.data.synth.presets.PRESET_LAYOUT`).
        **overrides: any :class:`~sga.data.synth.presets.SynthConfig` field.

    Returns:
        The dataset root `out`.

    Raises:
        FileExistsError: `out` exists, is not empty and holds another dataset
            (or one whose writer was killed before it finished).
        DataError: another process held `out`'s writer lock for longer than
            :data:`~sga.data.durable.LOCK_TIMEOUT`.
    """
    cfg = make_config(preset, **overrides)
    layout = PRESET_LAYOUT.get(preset, "released") if layout is None else layout
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; choose from {LAYOUTS}")
    out = Path(out)
    desc = _description(cfg, seed, preset, layout)
    out.parent.mkdir(parents=True, exist_ok=True)
    with writer_lock(out):  # a second run waits, then finds the dataset
        recover(out)  # a swap that a kill interrupted: finish or undo it
        remove_stale_temporaries(out)
        if out.exists() or out.is_symlink():
            if is_complete(out) and _same_dataset(
                out / "meta_data" / "generator.json", desc
            ):
                return out
            if not out.is_dir() or (occupied(out) and not overwrite):
                what = "" if is_complete(out) else " (or an unfinished one)"
                raise FileExistsError(
                    f"{out} exists and holds another dataset{what} "
                    "(pass overwrite=True / --overwrite)"
                )
        with replace_folder(out, lock=False) as tmp:
            _build(tmp, cfg, seed, desc, workers, progress, layout)
    return out


def _build(
    tmp: Path,
    cfg: SynthConfig,
    seed: int,
    desc: dict,
    workers: int,
    progress: bool,
    layout: str,
) -> None:
    """The dataset's files in the temporary folder `tmp`."""
    rooms = make_rooms(cfg, seed)
    strings = sorted(set().union(*(r.strings() for r in rooms)))
    feats = label_features(strings, seed, cfg)
    results = _run(rooms, feats, cfg, seed, tmp, workers, progress, layout)
    lo, span = _frame_range(cfg)
    if layout == "compact":
        params = {"scale": span, "k": KNN_K, "max_dist": KNN_MAX_DIST}
        shards = [tuple(x) for r in results for x in r["shards"]]
        write_compact_index(tmp, params, shards)
    b = -lo
    meta = {
        "x": [-b, b],
        "y": [-b, b],
        "z": [-b, b],
        "feature_dim": VL_DIM,
        "scale": 2 * b,
    }
    (tmp / "meta_data").mkdir(exist_ok=True)
    (tmp / "meta_data" / "meta_data.json").write_text(json.dumps(meta) + "\n")
    (tmp / "meta_data" / "generator.json").write_text(
        json.dumps(desc, indent=1, sort_keys=True) + "\n"
    )


def _run(
    rooms: list[Room],
    feats: Features,
    cfg: SynthConfig,
    seed: int,
    root: Path,
    workers: int,
    progress: bool,
    layout: str,
) -> list[dict]:
    from tqdm import tqdm

    bar = tqdm(
        total=len(rooms),
        desc="synthetic ScanNet-SG",
        unit="scene",
        file=sys.stderr,
        disable=not progress,
    )
    results = []
    try:
        if workers <= 1:
            with _one_blas_thread():
                for room in rooms:
                    results.append(render_scene(room, feats, cfg, seed, root, layout))
                    bar.update()
        else:
            ctx = mp.get_context("spawn")
            with ctx.Pool(
                workers,
                initializer=_init_worker,
                initargs=(feats, cfg, seed, str(root), layout),
            ) as pool:
                for r in pool.imap_unordered(_work, rooms):
                    results.append(r)
                    bar.update()
    finally:
        bar.close()
    return sorted(results, key=lambda r: r["scene"])


def _parse_value(v: str) -> object:
    try:
        return json.loads(v)
    except json.JSONDecodeError:
        return v


def main(argv: list[str] | None = None) -> None:
    """Command line entry point (see the module docstring)."""
    p = argparse.ArgumentParser(
        prog="python -m sga.data.synth", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--out", type=Path, help="dataset root to create")
    p.add_argument(
        "--text-table",
        action="store_true",
        help="write the label-embedding table of the presets' labels (TABLE_PRESETS"
        " x TABLE_SEEDS) for machines without SBERT, and exit",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--preset", default="default", choices=sorted(PRESETS))
    p.add_argument(
        "--layout",
        choices=LAYOUTS,
        help="released (pickles) or compact (native shards); default: the preset's",
    )
    p.add_argument("--workers", type=int, default=1)
    p.add_argument(
        "--scenes",
        type=int,
        nargs=3,
        metavar=("TRAIN", "VAL", "TEST"),
        help="number of scenes per split (overrides the preset)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a generator parameter (JSON value)",
    )
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    if a.text_table:
        print(write_table(table_strings()))
        return
    if a.out is None:
        p.error("--out is required")
    overrides: dict = {}
    if a.scenes:
        overrides.update(n_train=a.scenes[0], n_val=a.scenes[1], n_test=a.scenes[2])
    for kv in a.set:
        k, _, v = kv.partition("=")
        overrides[k] = _parse_value(v)
    try:
        root = generate(
            a.out,
            seed=a.seed,
            preset=a.preset,
            workers=a.workers,
            progress=not a.no_progress,
            overwrite=a.overwrite,
            layout=a.layout,
            **overrides,
        )
    except FileExistsError as e:
        p.exit(2, f"{p.prog}: error: {e}\n")
    print(root)


if __name__ == "__main__":
    main()
