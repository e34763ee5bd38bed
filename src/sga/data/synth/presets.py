"""Knobs and size presets of the synthetic ScanNet-SG generator (no shapes here)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

LAYOUTS = ("released", "compact")  # see sga.data.synth.generate


def _checked(name: str, value: object, default: object) -> object:
    """`value` for field `name`, typed like its `default` (TypeError otherwise)."""
    number = (int, float)
    if isinstance(default, tuple):
        ok = (
            isinstance(value, (list, tuple))
            and len(value) == len(default)
            and all(
                isinstance(v, int if isinstance(d, int) else number)
                and not isinstance(v, bool)
                for d, v in zip(default, value, strict=False)
            )
        )
        if ok:
            return tuple(type(d)(v) for d, v in zip(default, value, strict=True))
    elif isinstance(default, bool):
        if isinstance(value, bool):
            return value
    elif isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif isinstance(default, float):
        if isinstance(value, number) and not isinstance(value, bool):
            return float(value)
    else:
        return value
    raise TypeError(
        f"synthetic-data parameter {name}: expected a value like {default!r},"
        f" got {value!r}"
    )


@dataclass(frozen=True)
class SynthConfig:
    """All parameters of :func:`sga.data.synth.generate` (defaults = calibrated).

    Sizes:
        n_train, n_val, n_test: scenes (rooms) per split; each has 2-3 scans.
        n_open_vocab: test scenes that also get the open-vocabulary group
            (-1 = all test scenes).
        p_three_scans: probability that a scene has 3 scans instead of 2.
        traj_len: camera poses per scan trajectory (the scan graph fuses them).
        frames_per_scan: self-scan F2S pairs per scan; each ordered pair of scans
            gets `frames_per_scan // (scans - 1)` cross-scan pairs.
        subscans_per_pair: S2S pairs per unordered pair of scans of a scene.
        chunk: samples per pkl file at most.

    Rooms:
        room_nodes_median, room_nodes_sigma: log-normal object count of a room.
        p_repeat: chance that the next object repeats a label already in the room
            (a Chinese-restaurant draw: many cabinets, many chairs).
        p_adjacent: chance that a repeated floor/wall object is put right beside
            an instance of its label (rows of cabinets, windows).
        p_fuse: chance that a scan fuses such an adjacent pair into one node
            (under-segmentation: the frame sees two, the map has one).
        p_remove, p_move, add_rate: rescan changes (fraction of movable objects
            removed/moved, fraction of the room's objects added).
        cross_min_matched: a cross-scan F2S pair uses a frame of one scan only
            if at least this fraction of its nodes has a counterpart in the other
            scan's map (frames mostly of removed, added or unmapped objects are
            skipped); the rule applies to cross-scan pairs only.

    Camera and detection:
        width, height, focal: pinhole camera (pixels); near, far: depth range (m).
        vis_thr: visible fraction of an object's sample points needed to detect it.
        min_px: smallest projected extent (pixels) that is detected.
        p_miss: missed detection chance of a visible object (grows with occlusion).
        spurious_rate: expected spurious frame nodes per frame.
        p_split: chance that a frame splits a large object into two nodes.
        frame_pos_noise, frame_size_noise: frame node noise (m, relative).
        scan_pos_noise, scan_size_noise: fused-map node noise (m, relative).

    Vision-language features (unit directions mixed with these weights):
        vl_global: shared mean direction of all GroundingDINO-like features.
        vl_label: label prototype (correlated with the label's SBERT vector
            through `vl_label_text`, the rest is a random per-label direction);
            vl_label_spread: log-normal spread of its weight across labels
            (generic vs distinctive labels).
        vl_rank: decay length of the feature spectrum (real features have about
            10 effective dimensions).
        vl_instance: per physical object; vl_instance_spread: its log-normal
            spread across objects.
        vl_scan: per (object, scan) offset (lighting, fusion in another scan).
        vl_view: per observation noise; vl_occlusion: extra noise times the
            occluded fraction; vl_open_vocab: factor on the view noise of the
            open-vocabulary group (free-form prompts); max_views: views averaged
            into a map node; subscan_max_views: the same for subscan nodes (a
            subscan is fused on the fly from fewer, less curated views).
        vl_norm: norm of the written features.

    Open vocabulary:
        n_aliases: (min, max) names per object (paraphrases, fine-grained names,
            attribute phrases); p_primary: chance that a view uses the first one.
        p_attribute: chance that an alias carries a colour/size attribute.
        extra_rate: everyday objects per ScanNet object that only a tagger names.

    Subscans:
        piece: (min, max) fraction of a trajectory in one subscan.
    """

    n_train: int = 160
    n_val: int = 24
    n_test: int = 30
    n_open_vocab: int = -1
    p_three_scans: float = 0.3
    traj_len: int = 80
    frames_per_scan: int = 24
    subscans_per_pair: int = 8
    chunk: int = 2000

    room_nodes_median: float = 23.0
    room_nodes_sigma: float = 0.45
    min_nodes: int = 3
    max_nodes: int = 66
    p_repeat: float = 0.45
    p_adjacent: float = 0.5
    p_fuse: float = 0.35
    p_remove: float = 0.08
    p_move: float = 0.25
    add_rate: float = 0.06
    cross_min_matched: float = 0.75

    width: int = 640
    height: int = 480
    focal: float = 520.0
    near: float = 0.3
    far: float = 6.0
    vis_thr: float = 0.2
    min_px: float = 28.0
    p_miss: float = 0.06
    spurious_rate: float = 0.15
    p_split: float = 0.0
    frame_pos_noise: float = 0.05
    frame_size_noise: float = 0.12
    scan_pos_noise: float = 0.02
    scan_size_noise: float = 0.05

    vl_global: float = 1.0
    vl_label: float = 0.45
    vl_label_spread: float = 0.3
    vl_label_text: float = 0.8
    vl_rank: float = 6.0
    vl_instance: float = 0.07
    vl_instance_spread: float = 0.7
    vl_scan: float = 0.05
    vl_view: float = 0.38
    vl_occlusion: float = 0.15
    vl_open_vocab: float = 1.35
    max_views: int = 12
    subscan_max_views: int = 5
    vl_norm: float = 5.3

    n_aliases: tuple[int, int] = (2, 4)
    p_primary: float = 0.4
    p_attribute: float = 0.6
    extra_rate: float = 0.6

    piece: tuple[float, float] = (0.2, 0.8)
    max_room: float = 10.0
    max_shift: float = 1.5

    def __post_init__(self) -> None:
        for name in ("max_views", "subscan_max_views", "traj_len"):
            if getattr(self, name) < 1:
                raise ValueError(f"synthetic-data parameter {name} must be >= 1")

    def replace(self, **overrides: object) -> SynthConfig:
        """A copy with some fields changed.

        Unknown names and values of the wrong type (an int for a float is fine; a
        pair must be a list or tuple of two numbers) raise TypeError naming the
        field.
        """
        names = {f.name for f in dataclasses.fields(self)}
        bad = sorted(set(overrides) - names)
        if bad:
            raise TypeError(f"unknown synthetic-data parameters: {bad}")
        fixed = {k: _checked(k, v, getattr(self, k)) for k, v in overrides.items()}
        return dataclasses.replace(self, **fixed)

    def to_dict(self) -> dict:
        """Plain JSON-able dict of all fields."""
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @property
    def bound(self) -> float:
        """Half-width (m) of a cube that holds every world and camera position."""
        room = (2 * (self.max_room / 2) ** 2) ** 0.5 + self.max_shift * 2**0.5
        return float(max(room, self.far * 1.25, 3.5))


PRESETS: dict[str, dict] = {
    "tiny": dict(
        n_train=2,
        n_val=1,
        n_test=1,
        traj_len=40,
        frames_per_scan=6,
        subscans_per_pair=3,
    ),
    "default": {},
    # the paper's ScanNet-SG-509: scenes 0-599 (here 560 training + 40
    # validation) with 2.13 scans each, 106 test scenes; about 557k F2S and
    # 13.4k S2S training pairs, 26.9k open-vocabulary test pairs. Like the
    # paper, which pairs every third frame of a sequence, every frame that
    # qualifies becomes a pair (frames_per_scan is only a cap): the trajectory
    # length sets the F2S count (traj_len 378 gave 546k, 390 gave 573k;
    # bench/bench_synth_paper.py measures it)
    "paper": dict(
        n_train=560,
        n_val=40,
        n_test=106,
        n_open_vocab=23,
        p_three_scans=0.13,
        traj_len=383,
        frames_per_scan=400,
        subscans_per_pair=19,
    ),
}


# the layout a preset is written in unless told: the paper-size set in the
# released layout would take about 10 GB (the pickles repeat the scan graph)
PRESET_LAYOUT: dict[str, str] = {"paper": "compact"}


def make_config(preset: str = "default", **overrides: object) -> SynthConfig:
    """The preset's config with `overrides` applied."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {sorted(PRESETS)}")
    return SynthConfig().replace(**{**PRESETS[preset], **overrides})
