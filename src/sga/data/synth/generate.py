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

import contextlib
import json
import multiprocessing as mp
import os
import sys
from pathlib import Path

from sga.data.cache import write_compact_index
from sga.data.durable import (
    is_complete,
    occupied,
    recover,
    remove_stale_temporaries,
    replace_folder,
    writer_lock,
)
from sga.data.scene_graph import KNN_K, KNN_MAX_DIST
from sga.data.synth.label_features import label_features
from sga.data.synth.presets import (
    LAYOUTS,
    PRESET_LAYOUT,
    SynthConfig,
    make_config,
)
from sga.data.synth.render import VL_DIM, Features
from sga.data.synth.room import Room
from sga.data.synth.scenes import make_rooms, render_scene
from sga.data.synth.writer import _frame_range

GENERATOR_VERSION = 3  # bump when the output of a preset changes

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
