"""`sga.Relocalizer` on synthetic trajectories: success, jumps, latency, memory.

Fixture (:func:`sga.data.synth.scenes.trajectory_frames`): `--rooms` default-preset
synthetic rooms; each room's map is the fused graph of its first scan, and the
frames are every camera pose of its second scan (a rescan: other viewpoints,
partly seen objects), in trajectory order, with the true pose in the map. The
odometry between consecutive frames is the true relative pose, and with
`--odom-noise` (default 2 % of the distance travelled and 1 deg per metre, plus
a floor of 0.005 m / 0.1 deg per frame) a noisy one. All rooms' maps are the
places (`--rooms` places).

Modes: single-frame (no odometry, window 1) and windowed (`--window`, noisy
odometry), zero-shot and with `--ckpt` (default: the `make demo` checkpoint
when it exists). A frame **succeeds** when the pose the relocaliser accepts is
in the right map within 0.5 m / 5 deg (and, stricter, 0.1 m / 2 deg); an
accepted pose outside 0.5 m / 5 deg is a **confident error**; a pose within them
that was not accepted (unsure) is counted apart, and so is how often an accepted
pose's error lies within the 90 % bounds it reports. Reported per
mode, for frames with at most 4 objects and with more: success rates, the
confident errors, the share of frames placed in the right map, the largest
jump between consecutive accepted poses beyond the odometry, the latency per
frame p50 / p99 by stage (one thread), and the peak resident memory.

With ``--stream N``, one relocaliser also runs an N-frame stream (a room's
trajectory, looped) and the resident memory at 10 % of it and at its end is
reported.

With ``--maps N``, the places are the rooms' maps and `N` minus as many maps of
other rooms (:func:`sga.data.synth.scenes.map_graph`, rooms no frame comes
from): place recall@1, success and latency among N maps (about 0.4 s per map
to render on one core here).

With ``--index``, the maps (the rooms' and, with ``--maps``, the others) are a
scene index built here with the checkpoint and ``--retrieval-ckpt`` (default:
the CLS module trained on the `make demo` checkpoint by ``python -m sga.fit fit
--config demo_retrieval.yaml --model.init_args.init_from
runs/demo/version_0/checkpoints/last.ckpt``), saved and loaded again, so the
relocaliser reads it from disk (:class:`sga.pipelines.place_maps.IndexMaps`):
the places are its CLS search, and only the checkpoint's modes run.

With ``--calibrate``, the same modes run on the rooms of `--calibration-seed`
(default 1 2 3, other rooms than the benchmark's seed 0) and, per answer source
(frame, window), the 90 % quantile of an accepted answer's error over its
Gaussian bound (the larger of the rotation's and the translation's ratio) is
written to `bench/results/relocalize_calibration.json`: the scales that
`sga.pipelines.relocalizer.BOUND_SCALE` holds. Rows per seed, source and frame
size follow, with how often the bound in use holds. Other seeds write
`relocalize_calibration_seeds<S>.json` (e.g. ``--calibration-seed 1``:
`_seeds1`).

Run: ``python bench/bench_relocalize.py [--rooms 8] [--ckpt CKPT] [--stream N
[--stream-only]] [--maps N] [--index [--retrieval-ckpt R]] [--calibrate]``;
with `--maps` the result is `relocalize_maps_N`, with `--index`
`relocalize_index_N`, with `--stream-only` `relocalize_stream_N`; another
`--seed` or `--window` than the defaults adds `_seed<S>_window<W>` (the window
is chosen on seed 1: ``--seed 1 --window 20 | 40 | 60``), and another
`--window-places` `_window_places<N>` (chosen on seed 1 too: ``--seed 1
--window-places 0 | 1``, with and without ``--index --maps 10000``).
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import DEMO_CKPT, ROOT, matcher_modes, save  # noqa: E402
from sga.pipelines.relocalizer import (  # noqa: E402
    BOUND_90,
    BOUND_SCALE,
    WINDOW,
    WINDOW_PLACES,
    Relocalizer,
    pose_gap,
)


def fixtures(n_rooms: int, seed: int) -> list[tuple]:
    """Per room: (map graph, [(frame graph, T_map_from_camera)])."""
    from sga.data.synth.label_features import label_features
    from sga.data.synth.presets import make_config
    from sga.data.synth.room import make_room
    from sga.data.synth.scenes import trajectory_frames

    cfg = make_config("default")
    rooms = [make_room(80_000 + i, "test", seed, cfg, False) for i in range(n_rooms)]
    rooms = [r for r in rooms if r.num_scans >= 2]
    feats = label_features(
        sorted(set().union(*(r.strings() for r in rooms))), seed, cfg
    )
    return [trajectory_frames(r, feats, cfg, seed, scan=1, map_scan=0) for r in rooms]


def distractor_maps(n: int, seed: int) -> list:
    """`n` map graphs of rooms that no frame comes from (module docstring)."""
    from sga.data.synth.label_features import label_features
    from sga.data.synth.presets import make_config
    from sga.data.synth.room import make_room
    from sga.data.synth.scenes import map_graph

    cfg = make_config("default")
    rooms = [make_room(200_000 + i, "test", seed, cfg, False) for i in range(n)]
    feats = label_features(
        sorted(set().union(*(r.strings() for r in rooms))), seed, cfg
    )
    return [map_graph(r, feats, cfg, seed) for r in rooms]


CALIBRATION_SEEDS = [1, 2, 3]  # the rooms BOUND_SCALE is calibrated on
RETRIEVAL_CKPT = ROOT / "runs/demo_retrieval/version_0/checkpoints/last.ckpt"


def map_index(maps: list, names: list[str], aligner, retrieval, folder: Path):
    """The maps as a scene index in `folder`, loaded back from disk, and the
    seconds the build took."""
    from sga.index import SceneIndex
    from sga.pipelines.place_maps import index_graphs

    t, index = time.perf_counter(), None
    for a in range(0, len(maps), 256):
        part = slice(a, a + 256)
        index = index_graphs(aligner, retrieval, maps[part], names[part], index=index)
    index.save(folder, overwrite=True)
    return SceneIndex.load(folder), time.perf_counter() - t


def index_recipe(folder: str | None) -> dict | None:
    """What this bench built the index in `folder` from (None: nothing there)."""
    path = Path(folder or "") / "bench.json"
    return json.loads(path.read_text()) if folder and path.is_file() else None


def noisy(odom: np.ndarray, rng: np.random.Generator, share: float, deg: float):
    """`odom` with drift: `share` of the distance and `deg` degrees per metre."""
    d = float(np.linalg.norm(odom[:3, 3]))
    yaw = np.radians(rng.normal(0, deg * d + 0.1))
    c, s = np.cos(yaw), np.sin(yaw)
    e = np.eye(4)
    e[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    e[:3, 3] = rng.normal(0, share * d + 0.005, 3)
    return odom @ e


def run(
    rooms,
    names,
    aligner,
    window: int,
    noise: tuple[float, float],
    seed: int,
    others: list | None = None,
    index=None,
    shortlist: int = 0,
    window_places: int = WINDOW_PLACES,
):
    """Every room's frames through one relocaliser over the rooms' maps (and
    the maps `others`, named `other<i>`), or over `index` (a scene index of
    them and its retrieval model)."""
    rng = np.random.default_rng(seed)
    others = others or []
    maps = [m for m, _ in rooms] + others
    names = list(names) + [f"other{i}" for i in range(len(others))]
    if index is not None:
        store, retrieval = index
        reloc = Relocalizer(
            store,
            aligner=aligner,
            retrieval=retrieval,
            window=window,
            shortlist=shortlist,
            window_places=window_places,
        )
    else:
        reloc = Relocalizer(
            maps, names, aligner, window=window, window_places=window_places
        )
    rows = []
    for k, (_, frames) in enumerate(rooms):
        reloc.reset()
        prev_T, prev_accepted = None, None
        for f, T in frames:
            odom = None
            if window > 1 and prev_T is not None:
                odom = noisy(np.linalg.inv(prev_T) @ T, rng, *noise)
            out = reloc.localize(f, odom)
            ok = strict = wrong = unsure_ok = False
            covered = ratio = None
            jump = 0.0
            if not out.accepted and out.map == names[k] and out.source != "odometry":
                if out.T_map_from_frame is not None:
                    deg, m = pose_gap(out.T_map_from_frame, T)
                    unsure_ok = m <= 0.5 and deg <= 5
            if out.accepted and out.map == names[k]:
                deg, m = pose_gap(out.T_map_from_frame, T)
                ok, strict = (m <= 0.5 and deg <= 5), (m <= 0.1 and deg <= 2)
                wrong = not ok
                if out.rotation_bound_deg is not None:
                    covered = (
                        deg <= out.rotation_bound_deg and m <= out.translation_bound_m
                    )
                    # the error over the unscaled Gaussian bound (--calibrate)
                    ratio = max(
                        deg / max(BOUND_90 * out.rotation_std_deg, 1e-12),
                        m / max(BOUND_90 * out.translation_std_m, 1e-12),
                    )
                if prev_accepted is not None and odom is not None:
                    jump = pose_gap(prev_accepted @ odom, out.T_map_from_frame)[1]
            elif out.accepted:
                wrong = True
            prev_accepted = out.T_map_from_frame if out.accepted else None
            rows.append(
                {
                    "small": f.num_nodes <= 4,
                    "ok": ok,
                    "strict": strict,
                    "wrong": wrong,
                    "unsure_ok": unsure_ok,
                    "covered": covered,
                    "ratio": ratio,
                    "source": out.source,
                    "map": out.places[0][0] == names[k] if out.places else False,
                    "jump": jump,
                    "lat": out.latency_ms,
                }
            )
            prev_T = T
    return rows


def summary(rows: list[dict], mode: str) -> list[dict]:
    out = []
    for part, sel in (
        ("frames with <= 4 objects", [r for r in rows if r["small"]]),
        ("frames with > 4 objects", [r for r in rows if not r["small"]]),
        ("all frames", rows),
    ):
        if not sel:
            continue
        lat = {
            stage: np.array([r["lat"].get(stage, 0.0) for r in sel])
            for stage in ("places", "frame", "window", "total")
        }
        out.append(
            {
                "mode": mode,
                "frames": part,
                "n": len(sel),
                "success 0.5 m / 5 deg": round(
                    float(np.mean([r["ok"] for r in sel])), 3
                ),
                "success 0.1 m / 2 deg": round(
                    float(np.mean([r["strict"] for r in sel])), 3
                ),
                "confident errors": int(sum(r["wrong"] for r in sel)),
                "right but not accepted": round(
                    float(np.mean([r["unsure_ok"] for r in sel])), 3
                ),
                "error within its 90 % bound": round(
                    float(np.mean([c for r in sel if (c := r["covered"]) is not None]))
                    if any(r["covered"] is not None for r in sel)
                    else float("nan"),
                    3,
                ),
                "right place top-1": round(float(np.mean([r["map"] for r in sel])), 3),
                "largest jump (m)": round(float(max(r["jump"] for r in sel)), 3),
                "latency p50 / p99 (ms)": f"{np.percentile(lat['total'], 50):.1f} / "
                f"{np.percentile(lat['total'], 99):.1f}",
                "frame / window p50 (ms)": f"{np.median(lat['frame']):.1f} / "
                f"{np.median(lat['window']):.1f}",
            }
        )
    return out


def stream_memory(rooms, names, n: int, seed: int) -> dict:
    """Resident memory of one relocaliser over an `n`-frame stream (one room's
    trajectory, looped, with its odometry): at 10 % of the stream and at its end."""
    import psutil

    (m, frames), rng = rooms[0], np.random.default_rng(seed)
    reloc = Relocalizer([m], names[:1])
    proc, at = psutil.Process(), {}
    prev = None
    t = time.perf_counter()
    for i in range(n):
        f, T = frames[i % len(frames)]
        odom = None if prev is None else noisy(np.linalg.inv(prev) @ T, rng, 0.02, 1.0)
        reloc.localize(f, odom)
        prev = T
        if (i + 1) % max(n // 10, 1) == 0 or i + 1 == n:
            at[i + 1] = proc.memory_info().rss / 2**20
            print(f"frame {i + 1}: {at[i + 1]:.0f} MiB", flush=True)
    first = min(at)
    return {
        "mode": f"zero-shot stream of {n} frames (one map)",
        "frames": "memory",
        "n": n,
        f"RSS at frame {first} (MiB)": round(at[first]),
        f"RSS at frame {n} (MiB)": round(at[n]),
        "growth": f"{100 * (at[n] / at[first] - 1):.1f} %",
        "RSS every 10 % (MiB)": [round(v) for _, v in sorted(at.items())],
        "ms per frame": round(1e3 * (time.perf_counter() - t) / n, 1),
    }


def calibrate(seeds: list[int], n_rooms: int, modes, window: int, noise) -> list[dict]:
    """Per mode and answer source, the 90 % quantile of error / Gaussian bound
    (module docstring) over the accepted answers in the right map, on the rooms
    of `seeds`; the scale of a source is the largest of its modes' (each
    matcher's bound must hold). Then, per seed, source and frame size, the same
    quantile and how often the bound in use holds."""
    got: list[tuple[int, str, dict]] = []  # (seed, mode, row)
    for seed in seeds:
        rooms = fixtures(n_rooms, seed)
        names = [f"room{k}" for k in range(len(rooms))]
        for mode, aligner in modes:
            for w in (1, window):
                got += [
                    (seed, mode, x)
                    for x in run(rooms, names, aligner, w, noise, seed)
                    if x["ratio"] is not None
                ]
    out = []
    for source in BOUND_SCALE:
        ratios: dict[str, list[float]] = {}
        for _, mode, x in got:
            if x["source"] == source:
                ratios.setdefault(mode, []).append(x["ratio"])
        per_mode = {m: float(np.quantile(r, 0.9)) for m, r in ratios.items()}
        out.append(
            {
                "source": source,
                "seeds": " ".join(map(str, seeds)),
                "frames": "all",
                "answers": sum(len(r) for r in ratios.values()),
                "90 % quantile of error / Gaussian bound, per mode": {
                    m: round(q, 3) for m, q in per_mode.items()
                },
                "scale (largest)": round(
                    max(per_mode.values(), default=float("nan")), 3
                ),
                "BOUND_SCALE in use": BOUND_SCALE[source],
            }
        )
        print(out[-1], flush=True)
    for seed in seeds:
        for source in BOUND_SCALE:
            for small, part in ((True, "<= 4 objects"), (False, "> 4 objects")):
                sel = [
                    (mode, x)
                    for s, mode, x in got
                    if s == seed and x["source"] == source and x["small"] == small
                ]
                if not sel:
                    continue
                by_mode: dict[str, list[dict]] = {}
                for mode, x in sel:
                    by_mode.setdefault(mode, []).append(x)
                out.append(
                    {
                        "source": source,
                        "seeds": str(seed),
                        "frames": part,
                        "answers": len(sel),
                        "90 % quantile of error / Gaussian bound, per mode": {
                            m: round(
                                float(np.quantile([x["ratio"] for x in xs], 0.9)), 3
                            )
                            for m, xs in by_mode.items()
                        },
                        "error within the bound in use, per mode": {
                            m: round(float(np.mean([x["covered"] for x in xs])), 3)
                            for m, xs in by_mode.items()
                        },
                        "BOUND_SCALE in use": BOUND_SCALE[source],
                    }
                )
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rooms", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ckpt", default=None)
    p.add_argument("--zero-shot-only", action="store_true")
    p.add_argument("--odom-noise", type=float, nargs=2, default=(0.02, 1.0))
    p.add_argument("--window", type=int, default=WINDOW, help="frames in the window")
    p.add_argument(
        "--window-places",
        type=int,
        default=WINDOW_PLACES,
        help="places of the submap beside the track's map",
    )
    p.add_argument(
        "--stream", type=int, default=0, help="also run an N-frame stream for memory"
    )
    p.add_argument(
        "--stream-only",
        action="store_true",
        help="only the stream (result: relocalize_stream_N)",
    )
    p.add_argument(
        "--calibrate", action="store_true", help="calibrate the bounds' scales"
    )
    p.add_argument(
        "--calibration-seed",
        type=int,
        nargs="+",
        default=CALIBRATION_SEEDS,
        help="--calibrate: the rooms' seeds (not the benchmark's 0)",
    )
    p.add_argument(
        "--maps", type=int, default=0, help="places in all (the rooms' and others)"
    )
    p.add_argument(
        "--index", action="store_true", help="the maps as a scene index (on disk)"
    )
    p.add_argument("--retrieval-ckpt", default=str(RETRIEVAL_CKPT))
    p.add_argument(
        "--index-folder",
        default=None,
        help="--index: keep the index here, and read it from here when this bench "
        "built it with the same rooms, maps, seed and checkpoints",
    )
    p.add_argument(
        "--shortlist", type=int, default=0, help="--index: CLS candidates reranked"
    )
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    t = time.perf_counter()
    cmd = "python bench/bench_relocalize.py " + " ".join(argv or sys.argv[1:])
    if a.calibrate:
        seeds = list(a.calibration_seed)
        modes = matcher_modes(a.ckpt, a.zero_shot_only)
        rows = calibrate(seeds, a.rooms, modes, a.window, tuple(a.odom_noise))
        topic = "relocalize_calibration"
        if seeds != CALIBRATION_SEEDS:  # BOUND_SCALE's are these
            topic += "_seeds" + "-".join(map(str, seeds))
        save(topic, rows, cmd)
        return 0
    rooms = fixtures(a.rooms, a.seed)
    names = [f"room{k}" for k in range(len(rooms))]
    if a.stream_only:
        if not a.stream:
            p.error("--stream-only needs --stream N")
        row = stream_memory(rooms, names, a.stream, a.seed)
        row["peak RSS (MiB)"] = round(
            resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        )
        save(f"relocalize_stream_{a.stream}", [row], cmd)
        return 0
    n_others = max(a.maps - len(rooms), 0)
    recipe = {"rooms": len(rooms), "others": n_others, "seed": a.seed}
    reuse = a.index and index_recipe(a.index_folder) == {
        **recipe,
        "ckpt": str(a.ckpt or DEMO_CKPT),
        "retrieval": a.retrieval_ckpt,
    }
    others = distractor_maps(n_others, a.seed) if a.maps and not reuse else []
    print(f"{len(rooms)} rooms, {sum(len(f) for _, f in rooms)} frames "
          f"({time.perf_counter() - t:.0f} s)", flush=True)  # fmt: skip
    modes = matcher_modes(a.ckpt, a.zero_shot_only)
    results, index, tmp = [], None, tempfile.TemporaryDirectory()
    if a.index:  # the checkpoint's modes, over a scene index of every map
        modes = [(m, al) for m, al in modes if al is not None]
        if not modes or not Path(a.retrieval_ckpt).is_file():
            p.error("--index needs a checkpoint and --retrieval-ckpt (see --help)")
        folder = Path(a.index_folder or Path(tmp.name) / "ix")
        from sga.pipelines.retrieval_eval import load_retrieval_for

        retrieval = load_retrieval_for(a.retrieval_ckpt, modes[0][1].model)
        if reuse:  # built by this bench with the same rooms, maps and models
            from sga.index import SceneIndex

            store = SceneIndex.load(folder)
            print(f"index of {len(store)} maps read from {folder}", flush=True)
        else:
            maps = [m for m, _ in rooms] + others
            every = names + [f"other{i}" for i in range(len(others))]
            store, secs = map_index(maps, every, modes[0][1], retrieval, folder)
            recipe.update(ckpt=str(a.ckpt or DEMO_CKPT), retrieval=a.retrieval_ckpt)
            (folder / "bench.json").write_text(json.dumps(recipe))
            print(f"index of {len(store)} maps built in {secs:.0f} s", flush=True)
        index = (store, retrieval)
        others = [None] * n_others  # only their names are used over an index
    for mode, aligner in modes:
        for window in (1, a.window):
            label = (
                (f"{len(rooms) + len(others)} maps, " if a.maps or a.index else "")
                + ("scene index, " if a.index else "")
                + (f"rerank of {a.shortlist}, " if a.index and a.shortlist else "")
                + f"{mode}, "
                + (
                    f"window {window} + noisy odometry"
                    if window > 1
                    else "single frame"
                )
            )
            rows = run(
                rooms,
                names,
                aligner,
                window,
                tuple(a.odom_noise),
                a.seed,
                others,
                index,
                a.shortlist,
                a.window_places,
            )
            results += summary(rows, label)
            print(results[-1], flush=True)
    if a.stream:
        results.append(stream_memory(rooms, names, a.stream, a.seed))
        print(results[-1], flush=True)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    for r in results:
        r["peak RSS (MiB)"] = round(peak)
    if a.index:
        topic = f"relocalize_index_{len(rooms) + len(others)}"
        topic += f"_rerank{a.shortlist}" if a.shortlist else ""
    else:
        topic = f"relocalize_maps_{a.maps}" if a.maps else "relocalize"
    if a.seed != 0 or a.window != WINDOW:  # e.g. the window's choice on seed 1
        topic += f"_seed{a.seed}_window{a.window}"
    if a.window_places != WINDOW_PLACES:
        topic += f"_window_places{a.window_places}"
    save(topic, results, cmd)
    tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
