"""Relocalisation: frames arrive, the map answers "where am I". M: frame nodes,
P: places (stored maps), K: place candidates, W: frames in the window.

:class:`Relocalizer` places each frame graph (or small local submap) in one of
several prior maps. Per frame:

1. **Places.** The maps most like a graph are its candidates
   (:mod:`sga.pipelines.place_maps`): among scene graphs, by the cosine of
   their label descriptors (the normalised mean of the nodes' SBERT label
   embeddings); in a scene index (:mod:`sga.index`), by its CLS search.
2. **Frame.** A frame of at least `min_objects` objects (or one without a
   window, or whose window holds no more objects than it does) is aligned to
   its `places` candidates in turn (:func:`align`), the map of the current
   track first; the first answer taken for the same place ends the search,
   else the best one counts (:func:`_rank`: unsure before not, then the margin
   of the consistent set over chance's). Its answer does
   not lean on the odometry: a jump of the odometry is caught here.
3. **Window.** With odometry (`odom`: the frame's pose in the previous frame,
   4x4), the last `window` frames are moved into the current frame and fused
   into one local submap (:func:`sga.geometry.node_fusion.fuse_boxes`). A
   smaller frame is placed through its submap alone, and a larger one whose
   answer is not "same place" tries it too (the better answer wins). The
   submap is aligned to the map of the current track, and to its best
   `window_places` other places (without a track, to at least its best
   place). A frame with 3-4 distinctive objects is
   still placed when the geometry allows; otherwise the answer is unsure,
   never a confident wrong pose. A submap's answer follows the odometry that
   built it, so a large frame is never placed by it alone.

   Chosen on the calibration rooms (seed 1 of ``python
   bench/bench_relocalize.py``, 8 maps): aligning a small frame alone as
   well, and the submap to 3 places, placed no more frames and made one more
   confident error (checkpoint), at twice the latency. A submap aligned to
   one other place beside the track's placed the same frames with the same
   confident errors among 8 and among 10,000 indexed maps, at a higher p99
   (``--window-places 1``, ``bench/results/relocalize_*seed1*``): with a
   track, the submap checks the track's map alone; large frames, aligned
   alone to their own places first, still find another place. The frame's 3 places
   stay: among 10,000 indexed maps, where the right one is often the CLS
   second or third, a large frame's answers there start the tracks that the
   window then follows (with 1 place there, on the benchmark's rooms, 2 % of
   the frames were placed, not 15 %).
4. **Odometry gate.** An answer whose pose differs from the previous accepted
   pose moved by the odometry by more than `max_jump_m` / `max_jump_deg` is
   rejected (``rejected``), unless two answers in a row agree with each other
   and with the odometry between them (the track is then re-anchored: a wrong
   first answer does not lock the robot out).

Memory is bounded: the window holds at most `window` frames, nothing else grows
with the stream (a scene index's graphs are read on demand into a bounded
cache). With a checkpoint the maps' node descriptors are encoded once, at
construction (:meth:`sga.Aligner.database`), or read from the index. The
pose uncertainty is the linearised covariance of the verified matches
(:func:`sga.geometry.rigid.pose_covariance`), floored by the verification
tolerance of a point-like object; ``*_bound_*`` are the 90 % bounds of a
Gaussian with that covariance, scaled by :data:`BOUND_SCALE` of the answer's
source. A window's submap carries the odometry's drift, correlated between its
frames, which the residuals of one fit do not show: its Gaussian bound held in
47-65 % of the answers. The scales are calibrated on synthetic trajectories
(``python bench/bench_relocalize.py --calibrate``: the 90 % quantile of the
error over the Gaussian bound, the largest of the zero-shot and checkpoint
matchers', on the rooms of three other seeds than the benchmark's).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sga.data.scene_graph import SceneGraph
from sga.data.text import TEXT_DIM
from sga.geometry.node_fusion import Boxes, compile_fold, fuse_boxes
from sga.geometry.rigid import apply, is_rigid, pose_covariance
from sga.geometry.verification import INLIER_THRESHOLD
from sga.pipelines.align_candidates import with_text_dim
from sga.pipelines.align_graphs import ALLOCATOR, Alignment, align, option_problem
from sga.pipelines.place_maps import CACHE, SHORTLIST, GraphMaps, IndexMaps

#: frames fused into the local submap. Chosen on the calibration rooms (seed 1
#: of ``python bench/bench_relocalize.py --seed 1 --window W``), frames with at
#: most 4 objects placed within 0.5 m / 5 deg, zero-shot / checkpoint: 20 frames
#: 5.8 / 9.7 %, 40 frames 13.4 / 22.5 %, 60 frames 19.4 / 24.5 % with twice the
#: checkpoint's confident errors on them (6 / 3), its 90 % bound holding for 79 %
#: of them, at 1.4x the p99 latency of 40 (64 -> 88 ms with the checkpoint)
WINDOW = 40
MIN_OBJECTS = 5  # a smaller frame is placed through its window (Hydra asks 5)
PLACES = 3  # place candidates aligned per frame
#: the window's submap is aligned to the track's map alone (without a track, to
#: its best place): chosen on the calibration rooms (seed 1, module docstring)
WINDOW_PLACES = 0
MAX_JUMP_M = 0.5  # an accepted pose may move this much more than the odometry
MAX_JUMP_DEG = 5.0
#: chi quantile of 3 degrees of freedom at 90 %: the bound of a 3-D Gaussian
BOUND_90 = float(np.sqrt(6.251))
#: the Gaussian bound's scale per answer source (module docstring), the
#: calibrated quantile rounded up to a tenth: on the rooms of seeds 1, 2 and 3 a
#: window's (40 frames) is 2.18 (checkpoint; zero-shot 1.90), a frame's 1.13
#: (checkpoint; zero-shot 0.99). Seed 1 alone gave 2.29 and 0.80 (a frame's
#: bound was then kept at the Gaussian's, 1.0, and fell to 77 % on seed 2)
BOUND_SCALE = {"frame": 1.2, "window": 2.2}


def rotation_deg(R: np.ndarray) -> float:
    """The angle of a rotation matrix in degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def pose_gap(T0: np.ndarray, T1: np.ndarray) -> tuple[float, float]:
    """(degrees, metres) between two poses."""
    D = np.linalg.inv(T0) @ T1
    return rotation_deg(D[:3, :3]), float(np.linalg.norm(T1[:3, 3] - T0[:3, 3]))


@dataclass
class Localization:
    """The answer for one frame (one JSONL line of ``python -m sga.relocalize``).

    Attributes:
        frame: the frame's name; t: its timestamp (or None).
        places: the place candidates ``(map name, descriptor cosine)``, best
            first, of the graph that answered (the frame, or its window).
        map: the map the frame was placed in, or None.
        T_map_from_frame: `[4, 4]` the frame's pose in that map, or None.
        covariance: `[6, 6]` of the pose (rotation vector rad, translation m).
        rotation_std_deg, translation_std_m: the largest standard deviations.
        rotation_bound_deg, translation_bound_m: 90 % bounds of the error.
        confidence: share of the smaller graph's nodes agreeing with the pose.
        same_place: True, False or None (unsure).
        accepted: whether the pose is given as the robot's (same place, and not
            rejected by the odometry gate).
        source: ``"frame"``, ``"window"`` (the fused submap), ``"odometry"``
            (no accepted answer: the previous pose moved by the odometry), or
            ``"none"``.
        rejected: why an answer was rejected, or None.
        matches: ``(frame id, map id, score, verification)`` of the answer.
        num_consistent, num_consistent_by_chance: its consistent set and chance's.
        latency_ms: milliseconds per stage (``places``, ``frame``, ``window``,
            ``total``).
    """

    frame: str
    t: float | None = None
    places: list[tuple[str, float]] = field(default_factory=list)
    map: str | None = None
    T_map_from_frame: np.ndarray | None = None
    covariance: np.ndarray | None = None
    rotation_std_deg: float | None = None
    translation_std_m: float | None = None
    rotation_bound_deg: float | None = None
    translation_bound_m: float | None = None
    confidence: float = 0.0
    same_place: bool | None = False
    accepted: bool = False
    source: str = "none"
    rejected: str | None = None
    matches: list[tuple[str, str, float, str]] = field(default_factory=list)
    num_consistent: int = 0
    num_consistent_by_chance: int = 0
    latency_ms: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """Plain JSON-able data (matrices as nested lists, NaN as None)."""
        from sga.data.io.json_files import json_safe

        doc = {k: getattr(self, k) for k in self.__dataclass_fields__}
        doc["places"] = [{"map": m, "score": s} for m, s in self.places]
        doc["matches"] = [
            {"id_frame": a, "id_map": b, "score": s, "verification": v}
            for a, b, s, v in self.matches
        ]
        return json_safe(doc)


def _rank(r: Alignment) -> tuple:
    """Sort key of an answer: same place first, then unsure, then the margin of
    its consistent set over chance's, then its confidence."""
    word = {True: 2, None: 1, False: 0}[r.same_place]
    return (word, r.num_inliers - r.chance, r.confidence)


@dataclass
class _Frame:
    boxes: Boxes  # the frame's nodes, read once
    T_cur_from_frame: np.ndarray  # [4, 4] this frame in the current frame


class Relocalizer:
    """Places frames in prior maps, frame by frame (module docstring).

    Args:
        maps: the prior maps: scene graphs, or a :class:`~sga.index.SceneIndex`
            that keeps its scenes' graphs (``python -m sga.index build``), built
            with `aligner`'s encoder and `retrieval`'s CLS model.
        names: a name per map (default: each map's ``meta["source"]`` or index;
            an index names its scenes).
        aligner: a :class:`sga.Aligner` (its matcher, then verification), or
            None: zero-shot (VLM+Bert cosine), as :func:`align`.
        retrieval: an index's CLS model (:class:`~sga.models.SceneRetrievalModel`).
        window: frames fused into the local submap (1: no window).
        min_objects: smaller frames are placed through the window alone.
        places: place candidates aligned per frame.
        window_places: place candidates of the window's submap aligned beside
            the track's map (0: the track's map alone; without a track, the
            submap's best place at least).
        max_jump_m, max_jump_deg: the odometry gate (module docstring).
        align_options: more keyword arguments of :func:`align`.
        cache: stored graphs of an index kept in memory.
        shortlist: an index's CLS candidates reranked by node matching before
            the `places` best are aligned (0: the CLS order;
            :class:`~sga.pipelines.place_maps.IndexMaps`).

    Raises:
        ValueError: a window, places or window_places out of range, or an
            `align_options` tolerance that means nothing
            (:func:`~sga.pipelines.align_graphs.option_problem`).
    """

    def __init__(
        self,
        maps: Sequence[SceneGraph] | Any,
        names: Sequence[str] | None = None,
        aligner: Any | None = None,
        *,
        retrieval: Any | None = None,
        window: int = WINDOW,
        min_objects: int = MIN_OBJECTS,
        places: int = PLACES,
        window_places: int = WINDOW_PLACES,
        max_jump_m: float = MAX_JUMP_M,
        max_jump_deg: float = MAX_JUMP_DEG,
        align_options: dict | None = None,
        cache: int = CACHE,
        shortlist: int = SHORTLIST,
    ) -> None:
        if window < 1 or places < 1 or window_places < 0:
            raise ValueError(
                "window and places must be at least 1, window_places at least 0"
            )
        if hasattr(maps, "scene_graph"):  # a scene index
            if names is not None:
                raise ValueError("a scene index names its scenes: pass no names")
            allocator = (align_options or {}).get("allocator", ALLOCATOR)
            self.maps = IndexMaps(maps, aligner, retrieval, cache, shortlist, allocator)
        else:
            self.maps = GraphMaps(maps, names, aligner)
        self.aligner = aligner
        self.window = window
        self.min_objects = min_objects
        self.places = min(places, len(self.maps))
        self.window_places = min(window_places, len(self.maps))
        self.max_jump = (max_jump_m, max_jump_deg)
        self.align_options = dict(align_options or {})
        if why := option_problem(**self.align_options):
            raise ValueError(f"align_options: {why}")
        if window > 1:  # the window's fusion compiled now, not in a frame
            compile_fold()
        self.reset()

    def reset(self) -> None:
        """Forget the window and the track (a new run, or a kidnapped robot)."""
        self._frames: deque[_Frame] = deque(maxlen=self.window)
        self._track: tuple[int, np.ndarray] | None = None  # (map, T_map_from_cur)
        self._pending: tuple[int, np.ndarray] | None = None  # a rejected answer
        self._count = 0

    # -- the stages ----------------------------------------------------------

    def _place_candidates(self, graph: SceneGraph) -> list[tuple[int, float]]:
        """The maps to align `graph` with `(map, score)`, best first; the map of
        the current track stays among them."""
        keep = None if self._track is None else self._track[0]
        return self.maps.candidates(graph, self.places, keep)

    def _window_places(self, sub: SceneGraph) -> list[tuple[int, float]]:
        """The maps to align the window's submap with `(map, score)`: the map
        of the current track first, then the submap's best `window_places`
        others."""
        keep = None if self._track is None else self._track[0]
        others = self.window_places if keep is not None else max(self.window_places, 1)
        k = min(others + (keep is not None), len(self.maps))
        found = self.maps.candidates(sub, k, keep)
        kept = [c for c in found if c[0] == keep]
        return kept + [c for c in found if c[0] != keep][:others]

    def _align(
        self, graph: SceneGraph, places: list[int]
    ) -> tuple[int, Alignment] | None:
        """The best answer among the places, in their order; the first taken for
        the same place ends the search (the track's map comes first; maps
        without objects are passed over: None when no place is left). With a
        checkpoint the model first matches the frame against every place in
        one batch, from the maps' descriptors encoded once
        (:meth:`sga.Aligner.match_many`)."""
        places = [k for k in places if self.maps.num_nodes(k)]  # an empty map
        if not places:
            return None
        matched: list[dict | None] = [None] * len(places)
        if self.aligner is not None:  # one batch of pairs, maps encoded once
            graph = with_text_dim(graph, self.aligner.dims[1], "frame")
            allocator = self.align_options.get("allocator", ALLOCATOR)
            maps = self.maps.encoded(places)
            query = self.maps.query(graph)  # encoded by the place search
            matched = self.aligner.match_many(graph, maps, allocator, query=query)
        best = None
        for k, out in zip(places, matched, strict=True):
            r = align(
                graph,
                self.maps.graph(k),
                self.aligner,
                matched=out,
                **self.align_options,
            )
            if best is None or _rank(r) > _rank(best[1]):
                best = (k, r)
            if r.same_place:
                break
        return best

    def _larger_submap(self, frame: SceneGraph) -> SceneGraph | None:
        """The window's submap when it holds more objects than `frame`."""
        sub = self._submap()
        return sub if sub.num_nodes > frame.num_nodes else None

    def _submap(self) -> SceneGraph:
        frames = self._frames
        return fuse_boxes(
            [f.boxes for f in frames], [f.T_cur_from_frame for f in frames]
        )

    def _gate(self, k: int, T: np.ndarray) -> str | None:
        """Why an answer (map k, pose T) is rejected by the odometry, or None."""
        if self._track is None:
            return None
        k0, predicted = self._track
        if k != k0:
            name, track = self.maps.name(k), self.maps.name(k0)
            return f"map {name} while the track is in {track}"
        deg, m = pose_gap(predicted, T)
        if m > self.max_jump[0] or deg > self.max_jump[1]:
            return f"{m:.2f} m / {deg:.1f} deg from the odometry's prediction"
        return None

    # -- one frame -----------------------------------------------------------

    def localize(
        self,
        frame: SceneGraph,
        odom: np.ndarray | None = None,
        t: float | None = None,
        name: str | None = None,
    ) -> Localization:
        """Place one frame (module docstring).

        Args:
            frame: the frame graph, in its own (camera or body) frame.
            odom: `[4, 4]` the frame's pose in the previous frame (None: no
                odometry; the window and the track restart with this frame).
            t: its timestamp.
            name: its name in the answer (default: its index in the stream).

        Raises:
            ValueError: an `odom` that is not a finite rigid 4x4 matrix.
        """
        t0 = time.perf_counter()
        lat: dict[str, float] = {}
        name = str(self._count if name is None else name)
        self._count += 1
        if odom is None:
            self._frames.clear()
            self._track = self._pending = None
        else:
            odom = np.asarray(odom, dtype=np.float64)
            if not is_rigid(odom):
                raise ValueError("odom must be a finite rigid 4x4 matrix")
            inv = np.linalg.inv(odom)  # the stored frames into the new one
            for f in self._frames:
                f.T_cur_from_frame = inv @ f.T_cur_from_frame
            for key in ("_track", "_pending"):  # predicted by the odometry
                if (got := getattr(self, key)) is not None:
                    setattr(self, key, (got[0], got[1] @ odom))
        frame = with_text_dim(frame, TEXT_DIM, name)
        self._frames.append(_Frame(Boxes.of(frame), np.eye(4)))
        out = Localization(frame=name, t=t)

        small = frame.num_nodes < self.min_objects
        windowed = len(self._frames) > 1
        sub, lat_sub = None, 0.0
        if windowed and small:  # placed through its window, when that holds more
            s = time.perf_counter()
            sub = self._larger_submap(frame)
            lat_sub = 1e3 * (time.perf_counter() - s)
        best, source, used = None, "none", frame
        aligned_alone = sub is None and frame.num_nodes > 0
        if aligned_alone:
            s = time.perf_counter()
            found = self._place_candidates(frame)
            out.places = [(self.maps.name(k), score) for k, score in found]
            lat["places"] = 1e3 * (time.perf_counter() - s)
            s = time.perf_counter()
            best, source = self._align(frame, [k for k, _ in found]), "frame"
            lat["frame"] = 1e3 * (time.perf_counter() - s)
        if windowed and (small or best is None or not best[1].same_place):
            s = time.perf_counter()
            if not small:
                sub = self._larger_submap(frame)
            if sub is not None:
                found = self._window_places(sub)
                got = self._align(sub, [k for k, _ in found])
                wins = got is not None and (
                    best is None or _rank(got[1]) > _rank(best[1])
                )
                if wins or not aligned_alone:  # the places of the graph answering
                    out.places = [(self.maps.name(k), score) for k, score in found]
                if wins:
                    best, source, used = got, "window", sub
            lat["window"] = lat_sub + 1e3 * (time.perf_counter() - s)
        if best is not None:
            self._answer(out, best, used, source)
        if not out.accepted and self._track is not None:
            out.map, out.source = self.maps.name(self._track[0]), "odometry"
            out.T_map_from_frame, out.matches = self._track[1], []
        lat["total"] = 1e3 * (time.perf_counter() - t0)
        out.latency_ms = {k: round(v, 3) for k, v in lat.items()}
        return out

    def _answer(
        self,
        out: Localization,
        best: tuple[int, Alignment],
        graph: SceneGraph,
        source: str,
    ) -> None:
        """Fill `out` from the best answer; accept it or say why not."""
        k, r = best
        out.same_place, out.confidence = r.same_place, r.confidence
        out.num_consistent, out.num_consistent_by_chance = r.num_inliers, r.chance
        out.source = source
        if r.transformation is None:
            return
        T = r.transformation
        map_ = self.maps.graph(k)
        out.matches = [
            (graph.ids[i], map_.ids[int(r.matches0[i])],
             float(r.scores[i]), str(r.status[i]))
            for i in np.flatnonzero(r.matches0 >= 0)
        ]  # fmt: skip
        self._uncertainty(out, graph, map_, r, BOUND_SCALE[source])
        out.map, out.T_map_from_frame = self.maps.name(k), T
        if not r.same_place:
            return  # a pose, not the robot's: unsure, or not the same place
        why = self._gate(k, T)
        if why is not None and self._pending is not None and self._pending[0] == k:
            # two rejected answers in a row that agree through the odometry:
            # the track was the wrong one
            deg, m = pose_gap(self._pending[1], T)
            if m <= self.max_jump[0] and deg <= self.max_jump[1]:
                why, out.rejected = None, f"re-anchored (was: {why})"
        if why is None:
            out.accepted = True
            self._track, self._pending = (k, T), None
        else:
            out.rejected, self._pending = why, (k, T)

    def _uncertainty(
        self,
        out: Localization,
        graph: SceneGraph,
        map_: SceneGraph,
        r: Alignment,
        scale: float,
    ) -> None:
        """The pose covariance of the answer's pose-agreeing matches, and its
        90 % bounds (the Gaussian's times `scale`)."""
        sel = np.flatnonzero(np.isin(r.status, ("verified", "reassociated")))
        if len(sel) < 3:
            return
        moved = apply(r.transformation, graph.pos.double().numpy()[sel])
        res = moved - map_.pos.double().numpy()[r.matches0[sel]]
        upright = bool(r.info.get("upright"))
        cov = pose_covariance(moved, res, INLIER_THRESHOLD / 2, upright)
        rot = np.linalg.eigvalsh(cov[:3, :3]).max()
        tra = np.linalg.eigvalsh(cov[3:, 3:]).max()
        out.covariance = cov
        out.rotation_std_deg = float(np.degrees(np.sqrt(max(rot, 0.0))))
        out.translation_std_m = float(np.sqrt(max(tra, 0.0)))
        out.rotation_bound_deg = scale * BOUND_90 * out.rotation_std_deg
        out.translation_bound_m = scale * BOUND_90 * out.translation_std_m
