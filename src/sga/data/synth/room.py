"""Synthetic rooms: furnishing from the ScanNet vocabulary, rescans, open-vocab names.

O: physical objects of a room (over all its scans), S: scans of the room.
Everything here is cheap and runs in the parent process (phase 1), so the label
strings of the whole dataset are known before the SBERT model embeds them once.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sga.data.synth.presets import SynthConfig

VOCAB_PATH = Path(__file__).with_name("vocabulary.json")
FLOOR, WALL, ON_TOP = "floor", "wall", "on_top"


@dataclass(frozen=True)
class Vocabulary:
    """The derived ScanNet label vocabulary (see `scripts/make_vocabulary.py`)."""

    names: list[str]
    prob: np.ndarray  # [C] label frequencies
    size: np.ndarray  # [C, 3] typical box size (m)
    placement: list[str]
    wall_z: np.ndarray  # [C]
    support: np.ndarray  # [C] bool
    movable: np.ndarray  # [C] bool
    raw: list[list[str]]
    family: list[list[str]]
    colours: list[str]
    size_words: list[str]
    extra_names: list[str]
    extra_size: np.ndarray  # [X, 3]
    extra_placement: list[str]


@functools.lru_cache(maxsize=1)
def load_vocabulary(path: str | None = None) -> Vocabulary:
    """Load `vocabulary.json` (cached)."""
    d = json.loads(Path(path or VOCAB_PATH).read_text())
    cats = d["categories"]
    counts = np.array([c["count"] for c in cats], dtype=np.float64)
    return Vocabulary(
        names=[c["name"] for c in cats],
        prob=counts / counts.sum(),
        size=np.array([c["size"] for c in cats], dtype=np.float64),
        placement=[c["placement"] for c in cats],
        wall_z=np.array([c["wall_z"] for c in cats], dtype=np.float64),
        support=np.array([c["support"] for c in cats], dtype=bool),
        movable=np.array([c["movable"] and not c["support"] for c in cats]),
        raw=[c["raw"] for c in cats],
        family=[c["family"] for c in cats],
        colours=d["colours"],
        size_words=d["size_words"],
        extra_names=[e["name"] for e in d["extra_objects"]],
        extra_size=np.array([e["size"] for e in d["extra_objects"]], dtype=float),
        extra_placement=[e["placement"] for e in d["extra_objects"]],
    )


@dataclass
class ScanState:
    """Where the objects are during one scan (room frame, metres)."""

    present: np.ndarray  # [O] bool
    center: np.ndarray  # [O, 3]
    yaw: np.ndarray  # [O]


@dataclass
class Room:
    """A furnished room with its scans (phase-1 output, plain data, picklable)."""

    index: int
    split: str
    dims: np.ndarray  # [3] width (x), depth (y), height (z); room spans +-dims/2, z>=0
    labels: list[str]  # ScanNet category per object
    size: np.ndarray  # [O, 3] length, width, height (box axes x, y, z)
    placement: list[str]
    ov_only: np.ndarray  # [O] bool: objects only an open-vocabulary tagger names
    aliases: list[list[str]]  # [O] open-vocabulary names, the first is primary
    states: list[ScanState]
    adjacent: list[tuple[int, int]]  # touching same-label pairs (fusable)
    world_from_room: list[np.ndarray]  # [S] 4x4, z-up, own yaw + translation
    distractors: list[str]  # labels of spurious detections
    ov_distractors: list[str]
    open_vocab: bool = False
    support_of: dict[int, int] = field(default_factory=dict)

    @property
    def num_scans(self) -> int:
        """Number of scans S."""
        return len(self.states)

    def strings(self) -> set[str]:
        """All label texts this room can emit."""
        out = set(self.labels) | set(self.distractors)
        if self.open_vocab:
            out |= {a for al in self.aliases for a in al} | set(self.ov_distractors)
        return out


def scene_rng(seed: int, index: int, stage: int) -> np.random.Generator:
    """Independent generator per (dataset seed, scene index, stage)."""
    return np.random.default_rng(np.random.SeedSequence([seed, index, stage]))


def _yaw_rot2(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def _footprint(center: np.ndarray, size: np.ndarray, yaw: float) -> np.ndarray:
    """Axis-aligned 2D bounds [xmin, ymin, xmax, ymax] of a yawed box."""
    half = np.abs(_yaw_rot2(yaw)) @ (size[:2] / 2)
    return np.concatenate([center[:2] - half, center[:2] + half])


class _Placer:
    """Places boxes in a room without floor overlaps."""

    def __init__(self, dims: np.ndarray, rng: np.random.Generator) -> None:
        self.dims, self.rng = dims, rng
        self.floor: list[np.ndarray] = []  # footprints of floor objects
        self.floor_idx: list[int] = []
        self.wall: list[tuple[int, float, float, float, float]] = []
        self.supports: list[tuple[int, np.ndarray, np.ndarray, float]] = []
        self.tops: list[tuple[np.ndarray, float]] = []

    def _free(self, fp: np.ndarray, ignore: int = -1) -> bool:
        w, d = self.dims[0] / 2, self.dims[1] / 2
        if fp[0] < -w or fp[1] < -d or fp[2] > w or fp[3] > d:
            return False
        for j, g in zip(self.floor_idx, self.floor, strict=True):
            if j == ignore:
                continue
            if fp[0] < g[2] and g[0] < fp[2] and fp[1] < g[3] and g[1] < fp[3]:
                return False
        return True

    def floor_pose(
        self, size: np.ndarray, against_wall: bool
    ) -> tuple[np.ndarray, float] | None:
        rng, (w, d) = self.rng, self.dims[:2] / 2
        for _ in range(30):
            if against_wall:
                side = int(rng.integers(4))
                yaw = side * np.pi / 2 + rng.normal(0, 0.03)
                along = rng.uniform(-1, 1)
                gap = size[1] / 2 + rng.uniform(0.02, 0.1)
                xy = [
                    np.array([along * w, -d + gap]),
                    np.array([w - gap, along * d]),
                    np.array([along * w, d - gap]),
                    np.array([-w + gap, along * d]),
                ][side]
            else:
                yaw = float(rng.integers(4)) * np.pi / 2 + rng.normal(0, 0.25)
                xy = rng.uniform(-1, 1, 2) * (self.dims[:2] / 2 - 0.3)
            c = np.array([xy[0], xy[1], size[2] / 2])
            if self._free(_footprint(c, size, yaw)):
                return c, float(yaw)
        return None

    def add_floor(
        self, i: int, c: np.ndarray, size: np.ndarray, yaw: float, support: bool
    ) -> None:
        self.floor.append(_footprint(c, size, yaw))
        self.floor_idx.append(i)
        if support:
            self.supports.append((i, c, size, yaw))

    def beside(
        self, c: np.ndarray, size: np.ndarray, yaw: float, ref: int
    ) -> np.ndarray | None:
        """Centre of a copy of a floor box right beside it (or None if blocked)."""
        for sign in self.rng.permutation([-1.0, 1.0]):
            off = _yaw_rot2(yaw) @ np.array(
                [sign * (size[0] + self.rng.uniform(0.0, 0.04)), 0.0]
            )
            c2 = c.copy()
            c2[:2] += off
            if self._free(_footprint(c2, size, yaw), ignore=ref):
                return c2
        return None

    def wall_pose(self, size: np.ndarray, z: float) -> tuple[np.ndarray, float]:
        rng, (w, d, h) = self.rng, self.dims / 2
        h = self.dims[2]
        best = None
        for _ in range(20):
            side = int(rng.integers(4))
            half = (w if side % 2 == 0 else d) - size[0] / 2 - 0.05
            along = rng.uniform(-1, 1) * max(half, 0.0)
            zc = float(np.clip(z + rng.normal(0, 0.05), size[2] / 2, h - size[2] / 2))
            if not any(
                s == side
                and abs(a - along) < (ln + size[0]) / 2
                and abs(zz - zc) < (hh + size[2]) / 2
                for s, a, ln, zz, hh in self.wall
            ):
                best = (side, along, zc)
                break
        if best is None:
            best = (side, along, zc)
        side, along, zc = best
        self.wall.append((side, along, size[0], zc, size[2]))
        gap = size[1] / 2 + 0.01
        xy = [
            np.array([along, -d + gap]),
            np.array([w - gap, along]),
            np.array([-along, d - gap]),
            np.array([-w + gap, -along]),
        ][side]
        return np.array([xy[0], xy[1], zc]), side * np.pi / 2

    def on_top(self, size: np.ndarray) -> tuple[np.ndarray, float, int] | None:
        if not self.supports:
            return None
        area = np.array([s[2][0] * s[2][1] for s in self.supports])
        k = int(self.rng.choice(len(self.supports), p=area / area.sum()))
        j, c, s, yaw = self.supports[k]
        room = np.maximum(s[:2] / 2 - size[:2] / 2, 0.0)
        for _ in range(6):  # avoid piling objects onto each other
            local = self.rng.uniform(-1, 1, 2) * room
            xy = c[:2] + _yaw_rot2(yaw) @ local
            r = max(size[:2]) / 2
            if all(np.hypot(*(xy - q)) > r + rq for q, rq in self.tops):
                break
        self.tops.append((xy, max(size[:2]) / 2))
        z = c[2] + s[2] / 2 + size[2] / 2
        return np.array([xy[0], xy[1], z]), yaw + self.rng.normal(0, 0.4), j


def _draw_labels(
    n: int, vocab: Vocabulary, cfg: SynthConfig, rng: np.random.Generator
) -> list[int]:
    """Category indices of a room: frequency draws with repeats (CRP-like)."""
    out: list[int] = []
    for _ in range(n):
        if out and rng.random() < cfg.p_repeat:
            out.append(out[int(rng.integers(len(out)))])
        else:
            out.append(int(rng.choice(len(vocab.names), p=vocab.prob)))
    return out


def _aliases(
    cat: int, vocab: Vocabulary, cfg: SynthConfig, rng: np.random.Generator
) -> list[str]:
    """Open-vocabulary names of one object (primary first)."""
    base = vocab.names[cat]
    pool = [base, *vocab.raw[cat], *vocab.family[cat][:6]]
    k = int(rng.integers(cfg.n_aliases[0], cfg.n_aliases[1] + 1))
    names: list[str] = []
    colour = vocab.colours[int(rng.integers(len(vocab.colours)))]
    word = vocab.size_words[int(rng.integers(len(vocab.size_words)))]
    for _ in range(4 * k):
        if len(names) == k:
            break
        noun = pool[int(rng.integers(len(pool)))] if rng.random() < 0.5 else base
        if rng.random() < cfg.p_attribute:
            noun = f"{colour if rng.random() < 0.7 else word} {noun}"
        if noun not in names:
            names.append(noun)
    return names or [base]


def _extra_aliases(
    x: int, vocab: Vocabulary, cfg: SynthConfig, rng: np.random.Generator
) -> list[str]:
    base = vocab.extra_names[x]
    colour = vocab.colours[int(rng.integers(len(vocab.colours)))]
    out = [base]
    if rng.random() < cfg.p_attribute:
        out.append(f"{colour} {base}")
    return out


def _room_frame(rng: np.random.Generator, cfg: SynthConfig) -> np.ndarray:
    """A random z-up world frame: yaw about z and a horizontal shift."""
    T = np.eye(4)
    yaw = rng.uniform(-np.pi, np.pi)
    T[:2, :2] = _yaw_rot2(yaw)
    T[:2, 3] = rng.uniform(-1, 1, 2) * cfg.max_shift
    return T


def make_room(
    index: int, split: str, seed: int, cfg: SynthConfig, open_vocab: bool
) -> Room:
    """Furnish one room and derive its 2-3 scan states (deterministic per seed)."""
    vocab = load_vocabulary()
    rng = scene_rng(seed, index, 1)
    n = int(
        np.clip(
            round(cfg.room_nodes_median * np.exp(rng.normal(0, cfg.room_nodes_sigma))),
            cfg.min_nodes,
            cfg.max_nodes,
        )
    )
    area = 6.0 + 0.9 * n
    aspect = rng.uniform(1.0, 1.8)
    wd = np.clip([np.sqrt(area * aspect), np.sqrt(area / aspect)], 2.5, cfg.max_room)
    dims = np.array([wd[0], wd[1], rng.uniform(2.5, 3.0)])
    placer = _Placer(dims, rng)
    cats = _draw_labels(n, vocab, cfg, rng)
    order = {FLOOR: 0, WALL: 1, ON_TOP: 2}
    cats.sort(key=lambda c: (order[vocab.placement[c]], -vocab.size[c].prod()))

    labels: list[str] = []
    sizes, centers, yaws, places, cat_of = [], [], [], [], []
    adjacent: list[tuple[int, int]] = []
    support_of: dict[int, int] = {}
    last_of: dict[int, int] = {}

    def put(cat: int, size: np.ndarray, place: str, c: np.ndarray, yaw: float) -> int:
        i = len(labels)
        labels.append(vocab.names[cat] if cat >= 0 else "")
        sizes.append(size)
        centers.append(c)
        yaws.append(yaw)
        places.append(place)
        cat_of.append(cat)
        return i

    for cat in cats:
        size = vocab.size[cat] * np.exp(rng.normal(0, 0.15, 3))
        place = vocab.placement[cat]
        prev = last_of.get(cat)
        if place == ON_TOP:
            pose = placer.on_top(size)
            if pose is not None:
                i = put(cat, size, place, pose[0], pose[1])
                support_of[i] = pose[2]
                last_of[cat] = i
                continue
            place = FLOOR
        if place == FLOOR:
            if (
                prev is not None
                and places[prev] == FLOOR
                and rng.random() < cfg.p_adjacent
            ):
                size = sizes[prev].copy()
                c2 = placer.beside(centers[prev], size, yaws[prev], prev)
                if c2 is not None:
                    i = put(cat, size, place, c2, yaws[prev])
                    placer.add_floor(i, c2, size, yaws[prev], bool(vocab.support[cat]))
                    adjacent.append((prev, i))
                    last_of[cat] = i
                    continue
            big = max(size[:2]) > 0.7 or vocab.support[cat]
            pose = placer.floor_pose(
                size, against_wall=bool(big and rng.random() < 0.7)
            )
            if pose is None:
                continue
            i = put(cat, size, place, pose[0], pose[1])
            placer.add_floor(i, pose[0], size, pose[1], bool(vocab.support[cat]))
            last_of[cat] = i
        else:  # wall
            size[1] = min(size[1], 0.3)
            c, yaw = placer.wall_pose(size, float(vocab.wall_z[cat]))
            i = put(cat, size, place, c, yaw)
            last_of[cat] = i
    n_scannet = len(labels)
    ov_only = [False] * n_scannet
    if open_vocab:
        for _ in range(rng.poisson(cfg.extra_rate * max(n_scannet, 1))):
            x = int(rng.integers(len(vocab.extra_names)))
            size = vocab.extra_size[x] * np.exp(rng.normal(0, 0.15, 3))
            place = vocab.extra_placement[x]
            if place == WALL:
                c, yaw = placer.wall_pose(size, float(rng.uniform(0.3, 2.0)))
            else:
                pose = placer.on_top(size) if place == ON_TOP else None
                if pose is None:
                    fp = placer.floor_pose(size, against_wall=False)
                    if fp is None:
                        continue
                    c, yaw = fp
                else:
                    c, yaw = pose[0], pose[1]
            i = put(-1, size, place, c, yaw)
            labels[i] = vocab.extra_names[x]
            cat_of[i] = -2 - x
            ov_only.append(True)

    # aliases for the open-vocabulary group (drawn for every room: stable rng use)
    alias_rng = scene_rng(seed, index, 3)
    aliases = [
        _aliases(c, vocab, cfg, alias_rng)
        if c >= 0
        else _extra_aliases(-2 - c, vocab, cfg, alias_rng)
        for c in cat_of
    ]

    # scans: scan 0 is the base state, later scans move/remove/add objects
    n_scans = 3 if rng.random() < cfg.p_three_scans else 2
    base_c, base_y = np.array(centers), np.array(yaws)
    states = [ScanState(np.ones(len(labels), bool), base_c.copy(), base_y.copy())]
    movable = np.array([c >= 0 and bool(vocab.movable[c]) or c < -1 for c in cat_of])
    for _ in range(1, n_scans):
        present = np.ones(len(labels), bool)
        c, y = base_c.copy(), base_y.copy()
        for i in np.flatnonzero(movable):
            u = rng.random()
            if u < cfg.p_remove:
                present[i] = False
            elif u < cfg.p_remove + cfg.p_move:
                if places[i] == ON_TOP:
                    pose = placer.on_top(sizes[i])
                    if pose is not None:
                        c[i], y[i] = pose[0], pose[1]
                else:
                    d = rng.normal(0, 0.4, 2)
                    lim = dims[:2] / 2 - 0.2
                    c[i, :2] = np.clip(c[i, :2] + d, -lim, lim)
                    y[i] += rng.normal(0, 0.5)
        states.append(ScanState(present, c, y))
    # new objects appear in exactly one later scan
    for s in range(1, n_scans):
        for cat in _draw_labels(
            int(rng.poisson(cfg.add_rate * n_scannet)), vocab, cfg, rng
        ):
            size = vocab.size[cat] * np.exp(rng.normal(0, 0.15, 3))
            place = vocab.placement[cat]
            pose = placer.on_top(size) if place == ON_TOP else None
            if place == WALL:
                size[1] = min(size[1], 0.3)
                c, yaw = placer.wall_pose(size, float(vocab.wall_z[cat]))
            elif pose is None:
                fp = placer.floor_pose(size, against_wall=False)
                if fp is None:
                    continue
                c, yaw = fp
                place = FLOOR
            else:
                c, yaw = pose[0], pose[1]
            i = put(cat, size, place, c, yaw)
            ov_only.append(False)
            aliases.append(_aliases(cat, vocab, cfg, alias_rng))
            for k, st in enumerate(states):
                st.present = np.append(st.present, k == s)
                st.center = np.vstack([st.center, c])
                st.yaw = np.append(st.yaw, yaw)
    world = [_room_frame(rng, cfg) for _ in range(n_scans)]
    distractors = [
        vocab.names[int(rng.choice(len(vocab.names), p=vocab.prob))] for _ in range(6)
    ]
    ov_distractors = [
        a
        for a in (
            _aliases(int(rng.choice(len(vocab.names), p=vocab.prob)), vocab, cfg, rng)[
                0
            ]
            for _ in range(6)
        )
    ]
    return Room(
        index=index,
        split=split,
        dims=dims,
        labels=labels,
        size=np.array(sizes).reshape(-1, 3),
        placement=places,
        ov_only=np.array(ov_only, bool),
        aliases=aliases,
        states=states,
        adjacent=adjacent,
        world_from_room=world,
        distractors=distractors,
        ov_distractors=ov_distractors,
        open_vocab=open_vocab,
        support_of=support_of,
    )
