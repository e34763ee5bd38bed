"""One synthetic scene rendered: trajectories, fused scan graphs, frames and
subscans, and its F2S / S2S pairs. N: nodes of a graph.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sga.data.io import SPLITS
from sga.data.scene_graph import SceneGraph
from sga.data.synth.presets import (
    SynthConfig,
)
from sga.data.synth.render import Features, Node, SceneRenderer
from sga.data.synth.room import Room, make_room, scene_rng
from sga.data.synth.writer import OPEN_VOCAB_SCANS, _Writer, scan_id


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


def _fixture_renderer(room: Room, feats: Features, cfg: SynthConfig, seed: int):
    """The room's renderer and `graph(nodes, T)`, which makes a SceneGraph."""
    rnd = SceneRenderer(room, feats, cfg, seed)
    wr = _Writer(Path("."), cfg, feats, scene_rng(seed, room.index, 6))

    def graph(nodes: list[Node], T: np.ndarray) -> SceneGraph:
        return wr.scene_graph(wr.arrays(nodes, T), [str(i) for i in range(len(nodes))])

    return rnd, graph


def map_graph(
    room: Room, feats: Features, cfg: SynthConfig, seed: int, map_scan: int = 0
) -> SceneGraph:
    """The fused map graph of scan `map_scan` alone, as :func:`trajectory_frames`
    makes it (a place that no frame comes from: a distractor map)."""
    rnd, graph = _fixture_renderer(room, feats, cfg, seed)
    nodes = rnd.map_nodes(map_scan, np.arange(cfg.traj_len), False, fuse=True)
    return graph(nodes, room.world_from_room[map_scan])


def trajectory_frames(
    room: Room,
    feats: Features,
    cfg: SynthConfig,
    seed: int,
    scan: int = 0,
    map_scan: int = 0,
) -> tuple[SceneGraph, list[tuple[SceneGraph, np.ndarray]]]:
    """A relocalisation fixture without writing anything: the fused map graph of
    scan `map_scan` (in that scan's frame), and every frame graph of scan `scan`
    in trajectory order (camera frame, possibly empty) with its true pose in the
    map, ``T_map_from_camera`` `[4, 4]`. Consecutive poses give the odometry."""
    rnd, graph = _fixture_renderer(room, feats, cfg, seed)
    map_T = room.world_from_room[map_scan]
    scan_graph = graph(
        rnd.map_nodes(map_scan, np.arange(cfg.traj_len), False, fuse=True), map_T
    )
    frames = []
    for t in range(cfg.traj_len):
        cam = _camera_from_room(rnd, scan, t)
        nodes = rnd.frame_nodes(scan, t, False)
        frames.append((graph(nodes, cam), map_T @ np.linalg.inv(cam)))
    return scan_graph, frames
