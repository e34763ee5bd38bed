"""Synthetic observations: trajectories, visibility, fused maps, frames and subscans.

T: camera poses of a trajectory, O: objects of a room, P: sample points, D: VL dim.
Phase 2 of the generator: runs per scene in a worker, with the label features
(SBERT text vectors and VL label prototypes) computed once by the parent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sga.data.scene_graph import matrix_to_quat
from sga.data.synth.presets import SynthConfig
from sga.data.synth.room import Room, scene_rng

VL_DIM = 256
_RANK_CUT = 64  # spectral components drawn (exp(-64 / 12) < 0.005)
_GRID = np.stack(
    np.meshgrid(*[np.array([-0.45, 0.0, 0.45])] * 3, indexing="ij"), -1
).reshape(-1, 3)  # [P, 3] sample points in box units


@dataclass
class Features:
    """Label features shared by all scenes: text [L, 384], VL prototypes [L, D]."""

    index: dict[str, int]
    text: np.ndarray
    proto: np.ndarray  # label prototypes already scaled by their label weight
    glob: np.ndarray  # [D] shared mean direction
    basis: np.ndarray  # [D, D] low-rank spectrum of all random directions

    def random_dirs(
        self, rng: np.random.Generator, shape: tuple[int, ...]
    ) -> np.ndarray:
        """Unit random directions `[*shape, D]` with the features' spectrum."""
        b = self.basis[:, :_RANK_CUT].astype(np.float32)  # the tail is negligible
        x = rng.standard_normal((*shape, _RANK_CUT), dtype=np.float32) @ b.T
        return (x / np.linalg.norm(x, axis=-1, keepdims=True)).astype(np.float64)


@dataclass
class Node:
    """One node of a synthetic graph (room frame until written)."""

    members: tuple[int, ...]  # physical objects behind it (2 = fused or split)
    label: str
    center: np.ndarray  # [3] room frame
    size: np.ndarray  # [3] box extents along the box axes
    rot: np.ndarray  # [3, 3] box axes in the room frame
    vl: np.ndarray  # [D]


def rot_z(yaw: np.ndarray | float) -> np.ndarray:
    """Rotation(s) about z `[..., 3, 3]`."""
    yaw = np.asarray(yaw, dtype=np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(*yaw.shape, 3, 3)


def trajectory(
    room: Room, cfg: SynthConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A smooth scanning loop: camera-to-room rotations `[T, 3, 3]`, centres `[T, 3]`.

    Cameras follow OpenCV axes (x right, y down, z forward), walk an ellipse around
    the room and look outwards with sweeping yaw, pitch (down) and roll.
    """
    t = np.arange(cfg.traj_len) / cfg.traj_len
    ph = rng.uniform(0, 2 * np.pi, 4)
    turns = rng.choice([-1.0, 1.0])
    phi = turns * 2 * np.pi * t + ph[0]
    r = rng.uniform(0.15, 0.45, 2) * room.dims[:2]
    wob = 0.15 * np.sin(2 * np.pi * 3 * t + ph[1])
    xy = np.stack([(r[0] + wob) * np.cos(phi), (r[1] + wob) * np.sin(phi)], -1)
    z = rng.uniform(1.2, 1.6) + 0.1 * np.sin(2 * np.pi * 2 * t + ph[2])
    # look outwards, sideways and across the room in turn
    yaw = (
        phi
        + rng.uniform(0, 2 * np.pi)
        + 1.2 * np.sin(2 * np.pi * 2 * t + ph[3])
        + 0.5 * np.sin(2 * np.pi * 7 * t + ph[2])
    )
    pitch = -0.35 + 0.25 * np.sin(2 * np.pi * 5 * t + ph[1] * 2)
    roll = 0.12 * np.sin(2 * np.pi * 3 * t + ph[2] * 3) + rng.normal(0, 0.03, t.size)
    f = np.stack(
        [np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)], -1
    )
    right = np.cross(f, np.array([0.0, 0.0, 1.0]))
    right /= np.linalg.norm(right, axis=-1, keepdims=True)
    down = np.cross(f, right)
    cr, sr = np.cos(roll)[:, None], np.sin(roll)[:, None]
    right, down = cr * right + sr * down, -sr * right + cr * down
    R = np.stack([right, down, f], -1)  # columns = camera axes in the room
    centre = np.concatenate([xy, np.broadcast_to(z, t.shape)[:, None]], -1)
    return R, centre


def visibility(
    center: np.ndarray,
    rot: np.ndarray,
    size: np.ndarray,
    present: np.ndarray,
    R: np.ndarray,
    cam: np.ndarray,
    cfg: SynthConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Visible fraction `[O]` and visible extents `lo, hi [O, 3]` (box units), one pose.

    A sample point is visible when it projects into the image within the depth
    range and the ray from the camera to it crosses no other object's box.
    """
    n_obj = center.shape[0]
    frac = np.zeros(n_obj)
    lo = np.zeros((n_obj, 3))
    hi = np.zeros((n_obj, 3))
    local = _GRID[None] * size[:, None]  # [O, P, 3]
    pts = center[:, None] + np.einsum("oij,opj->opi", rot, local)  # [O, P, 3]
    pc = (pts - cam) @ R  # camera coordinates [O, P, 3]
    zc = pc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = cfg.focal * pc[..., 0] / zc
        v = cfg.focal * pc[..., 1] / zc
    inside = (
        (zc > cfg.near)
        & (zc < cfg.far)
        & (np.abs(u) < cfg.width / 2)
        & (np.abs(v) < cfg.height / 2)
        & present[:, None]
    )
    cand = np.flatnonzero(inside.any(1))
    if cand.size == 0:
        return frac, lo, hi
    # occluders: boxes in front of the camera that do not contain it
    cam_local = np.einsum("oji,oj->oi", rot, cam - center)  # [O, 3]
    half = size / 2 * 0.97
    contains = (np.abs(cam_local) < half).all(1)
    corners_z = ((center - cam) @ R)[:, 2] + np.linalg.norm(size, axis=1) / 2
    bulky = size.prod(1) > 0.02  # small items do not hide furniture
    occ = np.flatnonzero(present & ~contains & bulky & (corners_z > cfg.near))
    oi, pi = np.nonzero(inside[cand])
    owner = cand[oi]
    p = pts[owner, pi]  # [Q, 3]
    d = np.einsum("kji,qj->kqi", rot[occ], p - cam)  # [K, Q, 3] ray in box frames
    o = cam_local[occ][:, None]
    h = half[occ][:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1, t2 = (-h - o) * inv, (h - o) * inv
    tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
    hit = (tmax > np.maximum(tmin, 1e-6)) & (tmin < 0.98)
    hit &= occ[:, None] != owner[None]
    vis_q = ~hit.any(0)
    vis = np.zeros_like(inside)
    vis[owner, pi] = vis_q
    frac = vis.sum(1) / _GRID.shape[0]
    g = np.broadcast_to(_GRID, vis.shape + (3,))
    big = np.where(vis[..., None], g, np.inf).min(1)
    lo = np.where(np.isfinite(big), big, 0.0)
    big = np.where(vis[..., None], g, -np.inf).max(1)
    hi = np.where(np.isfinite(big), big, 0.0)
    return frac, lo, hi


class SceneRenderer:
    """Observes one room: scans, F2S frames and S2S subscans with their features."""

    def __init__(
        self, room: Room, feats: Features, cfg: SynthConfig, seed: int
    ) -> None:
        self.room, self.feats, self.cfg = room, feats, cfg
        self.rng = scene_rng(seed, room.index, 2)
        rng = self.rng
        n_obj, S = len(room.labels), room.num_scans
        self.inst = feats.random_dirs(rng, (n_obj,))
        self.inst_w = cfg.vl_instance * np.exp(
            cfg.vl_instance_spread * rng.standard_normal(n_obj)
        )
        self.scan_off = feats.random_dirs(rng, (S, n_obj))
        self.rot = [rot_z(st.yaw) for st in room.states]
        self.traj = [trajectory(room, cfg, rng) for _ in range(S)]
        T = cfg.traj_len
        self.det = np.zeros((S, T, n_obj), bool)
        self.frac = np.zeros((S, T, n_obj))
        self.lo = np.zeros((S, T, n_obj, 3))
        self.hi = np.zeros((S, T, n_obj, 3))
        for s, st in enumerate(room.states):
            R, cam = self.traj[s]
            for t in range(T):
                f, lo, hi = visibility(
                    st.center, self.rot[s], room.size, st.present, R[t], cam[t], cfg
                )
                self.frac[s, t], self.lo[s, t], self.hi[s, t] = f, lo, hi
            ext = (self.hi[s] - self.lo[s] + 0.45) * room.size  # [T, n_obj, 3]
            depth = np.linalg.norm(st.center[None] - cam[:, None], axis=-1)
            px = cfg.focal * ext.max(-1) / np.maximum(depth, 1e-3)
            miss = cfg.p_miss * (1.0 + 2.0 * (1.0 - self.frac[s]))
            self.det[s] = (
                (self.frac[s] >= cfg.vis_thr)
                & (px >= cfg.min_px)
                & (rng.random((T, n_obj)) >= miss)
            )
        self.noise = feats.random_dirs(rng, (S, T, n_obj))
        self.alias_pick = rng.random((S, T, n_obj))
        self.fuse = rng.random((S, max(len(room.adjacent), 1))) < cfg.p_fuse

    # -- features --------------------------------------------------------------
    def view_vl(
        self, o: int, s: int, t: int, label: str, open_vocab: bool = False
    ) -> np.ndarray:
        """VL feature `[D]` of object o seen by pose t of scan s, prompted by label."""
        c = self.cfg
        occl = 1.0 - self.frac[s, t, o]
        view = (c.vl_view + c.vl_occlusion * occl) * (
            c.vl_open_vocab if open_vocab else 1.0
        )
        return (
            c.vl_global * self.feats.glob
            + self.feats.proto[self.feats.index[label]]
            + self.inst_w[o] * self.inst[o]
            + c.vl_scan * self.scan_off[s, o]
            + view * self.noise[s, t, o]
        )

    def view_label(self, o: int, s: int, t: int, open_vocab: bool) -> str:
        """Label text of one observation (aliases vary per view in open vocab)."""
        if not open_vocab:
            return self.room.labels[o]
        al = self.room.aliases[o]
        u = self.alias_pick[s, t, o]
        if len(al) == 1 or u < self.cfg.p_primary:
            return al[0]
        k = 1 + int((u - self.cfg.p_primary) / (1 - self.cfg.p_primary) * (len(al) - 1))
        return al[min(k, len(al) - 1)]

    def _fused_vl(
        self, members: tuple[int, ...], s: int, views: np.ndarray, open_vocab: bool
    ) -> tuple[np.ndarray, str]:
        acc = np.zeros(VL_DIM)
        counts: dict[str, int] = {}
        n = 0
        for t in views:
            for o in members:
                if self.det[s, t, o]:
                    lab = self.view_label(o, s, t, open_vocab)
                    counts[lab] = counts.get(lab, 0) + 1
                    acc += self.view_vl(o, s, t, lab, open_vocab)
                    n += 1
        label = max(counts.items(), key=lambda kv: (kv[1], kv[0]))[0]
        return acc / max(n, 1), label

    # -- graphs ------------------------------------------------------------------
    def _eligible(self, s: int, open_vocab: bool) -> np.ndarray:
        st = self.room.states[s]
        return st.present & (open_vocab | ~self.room.ov_only)

    def map_nodes(
        self,
        s: int,
        poses: np.ndarray,
        open_vocab: bool,
        fuse: bool,
        max_views: int | None = None,
    ) -> list[Node]:
        """Fused map nodes of scan s from the poses `poses` (objects seen twice+);
        at most `max_views` (default `cfg.max_views`) views are averaged."""
        room, cfg, rng = self.room, self.cfg, self.rng
        st = room.states[s]
        seen = self.det[s][poses].sum(0) >= 2
        seen &= self._eligible(s, open_vocab)
        groups: list[tuple[int, ...]] = []
        used = np.zeros(len(room.labels), bool)
        if fuse:
            for k, (i, j) in enumerate(room.adjacent):
                if not (seen[i] and seen[j] and self.fuse[s, k]) or used[i] or used[j]:
                    continue
                gap = np.linalg.norm(st.center[i] - st.center[j])
                if gap > (room.size[i, 0] + room.size[j, 0]) / 2 + 0.1:
                    continue  # moved apart in this scan
                groups.append((i, j))
                used[[i, j]] = True
        groups += [(int(o),) for o in np.flatnonzero(seen & ~used)]
        cap = cfg.max_views if max_views is None else max_views
        nodes = []
        for g in groups:
            views = poses[self.det[s][poses][:, list(g)].any(1)]
            if views.size > cap:
                views = np.sort(rng.choice(views, cap, replace=False))
            vl, label = self._fused_vl(g, s, views, open_vocab)
            if len(g) == 1 or open_vocab:
                big = max(g, key=lambda o: room.size[o].prod())
                label = label if open_vocab else room.labels[big]
            center, size, rot = self._box(g, s)
            center = center + rng.normal(0, cfg.scan_pos_noise, 3)
            size = size * np.exp(rng.normal(0, cfg.scan_size_noise, 3))
            nodes.append(Node(g, label, center, size, rot, vl))
        return nodes

    def _box(
        self, g: tuple[int, ...], s: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        st, R = self.room.states[s], self.rot[s]
        if len(g) == 1:
            o = g[0]
            return st.center[o].copy(), self.room.size[o].copy(), R[o]
        ref = R[g[0]]
        corners = []
        for o in g:
            c = (
                st.center[o]
                + (_GRID[[0, 2, 6, 8, 18, 20, 24, 26]] / 0.9 * self.room.size[o])
                @ R[o].T
            )
            corners.append(c)
        loc = (np.concatenate(corners) - st.center[g[0]]) @ ref
        lo, hi = loc.min(0), loc.max(0)
        return st.center[g[0]] + ref @ ((lo + hi) / 2), hi - lo, ref

    def frame_nodes(self, s: int, t: int, open_vocab: bool) -> list[Node]:
        """Detections of pose t of scan s (room frame), incl. splits and spurious."""
        room, cfg, rng = self.room, self.cfg, self.rng
        st = room.states[s]
        R_wc, cam = self.traj[s][0][t], self.traj[s][1][t]
        nodes = []
        objs = np.flatnonzero(self.det[s, t] & self._eligible(s, open_vocab))
        for o in objs:
            lo, hi = self.lo[s, t, o], self.hi[s, t, o]
            # visible sample points -> visible part of the box (box units)
            lo, hi = np.maximum(lo - 0.225, -0.5), np.minimum(hi + 0.225, 0.5)
            parts = [(lo, hi)]
            if rng.random() < cfg.p_split and room.size[o].max() > 0.8:
                ax = int(np.argmax(room.size[o] * (hi - lo)))
                mid = (lo[ax] + hi[ax]) / 2
                a_hi, b_lo = hi.copy(), lo.copy()
                a_hi[ax], b_lo[ax] = mid, mid
                parts = [(lo, a_hi), (b_lo, hi)]
            label = self.view_label(o, s, t, open_vocab)
            base = self.view_vl(o, s, t, label, open_vocab)
            for k, (a, b) in enumerate(parts):
                local = (a + b) / 2 * room.size[o]
                center = st.center[o] + self.rot[s][o] @ local
                depth = float(np.linalg.norm(center - cam))
                center = center + rng.normal(
                    0, cfg.frame_pos_noise * (1 + depth / 3), 3
                )
                size = np.maximum((b - a) * room.size[o], 0.02) * np.exp(
                    rng.normal(0, cfg.frame_size_noise, 3)
                )
                vl = (
                    base
                    if k == 0
                    else base + cfg.vl_view * self.feats.random_dirs(rng, ())
                )
                nodes.append(Node((int(o),), label, center, size, self.rot[s][o], vl))
        for _ in range(rng.poisson(cfg.spurious_rate)):
            pool = room.ov_distractors if open_vocab else room.distractors
            label = pool[int(rng.integers(len(pool)))]
            depth = rng.uniform(1.0, cfg.far * 0.8)
            uv = rng.uniform(-0.4, 0.4, 2) * np.array([cfg.width, cfg.height])
            pc = np.array([uv[0] / cfg.focal * depth, uv[1] / cfg.focal * depth, depth])
            center = cam + R_wc @ pc
            vl = (
                cfg.vl_global * self.feats.glob
                + self.feats.proto[self.feats.index[label]]
                + cfg.vl_instance * self.feats.random_dirs(rng, ())
                + (cfg.vl_view + cfg.vl_occlusion) * self.feats.random_dirs(rng, ())
            )
            size = np.exp(rng.normal(-1.2, 0.5, 3))
            nodes.append(Node((), label, center, size, rot_z(rng.uniform(0, 6.3)), vl))
        return nodes


def _unit(x: np.ndarray) -> np.ndarray:
    """Rows scaled to unit norm."""
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def box_quat(size: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Extents sorted large to small `[3]` and the matching box quaternion (xyzw)."""
    perm = np.argsort(-size, kind="stable")
    R = rot[:, perm].copy()
    if np.linalg.det(R) < 0:
        R[:, 2] *= -1
    return size[perm], matrix_to_quat(R)
