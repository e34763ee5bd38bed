"""`sga.align` on robot scene graphs: the shared Hydra files (`shared/data/hydra`).

Pairs, each read with `sga.data.io.read_scene_graph` as `sga.align` reads them
(label spaces as a user gives them with `--labelspace`):

- `apartment 7 vs 27`: two Hydra runs of one apartment (uHumans2), both in the
  simulator's frame (true transform: identity);
- `MP3D partial DSG vs house (mpcat40)` / `(raw)`: Hydra's partial DSG of
  Matterport3D house x8F5xyUWy9e against the house's annotation, named in
  mpcat40 or in the annotators' raw categories (true transform: the house frame
  is Rz(+90 deg) of the DSG's);
- negatives: graphs of different places (the apartment against the house, the
  MP3D DSG against the apartment, each Hydra graph against synthetic rooms).

Graph A is moved by `--trials` random motions (any yaw, up to 5 m horizontally;
seeded). Ground truth (:func:`sga.pipelines.align_report.label_ground_truth`):
the same semantic label id (uHumans2 / mpcat40 ids, whatever the names) and
centres at most 1 m apart after the true transform, paired one-to-one at least
total distance. Reported per pair and mode (zero-shot; `--ckpt`): F1 of the final
matches and of the matcher's own (`raw`), the share of trials with the pose
within 5 deg / 0.5 m, the median pose error, how often `same_place` said
yes / unsure / no, and the median time of one `align`.

Run: ``python bench/bench_robot_graphs.py [--trials 5] [--ckpt CKPT]`` (with no
`--ckpt`, the `make demo` checkpoint is used when it exists).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import matcher_modes, save  # noqa: E402
from sga.data.errors import DataWarning  # noqa: E402
from sga.data.io import read_scene_graph  # noqa: E402
from sga.geometry.rigid import random_yaw_motion  # noqa: E402
from sga.metrics.registration import rre_deg, rte_m  # noqa: E402
from sga.pipelines.align_graphs import align  # noqa: E402
from sga.pipelines.align_report import label_ground_truth, metrics  # noqa: E402

HYDRA = Path(__file__).resolve().parents[2] / "shared/data/hydra"
RZ90 = np.array([[0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], float)


def graphs() -> dict[str, object]:
    """The shared Hydra graphs, read as `sga.align` reads them."""
    apt = HYDRA / "uhumans2_apartment_label_space.yaml"
    mp = HYDRA / "mpcat40_label_space.yaml"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataWarning)  # the refused file's fallback
        return {
            "apt7": read_scene_graph(HYDRA / "apartment_dsg.json", apt),
            "apt27": read_scene_graph(HYDRA / "apartment_igx_dsg.json", apt),
            "mp_dsg": read_scene_graph(
                HYDRA / "x8F5xyUWy9e_0_gt_partial_dsg_1447.json", mp
            ),
            "house40": read_scene_graph(HYDRA / "x8F5xyUWy9e.house", mp),
            "house_raw": read_scene_graph(
                HYDRA / "x8F5xyUWy9e.house", mp, vocabulary="raw"
            ),
        }


def synthetic_rooms(n: int, seed: int) -> list:
    """Scan graphs of `n` synthetic rooms (negatives for the robot graphs)."""
    from sga.data.synth.label_features import label_features
    from sga.data.synth.presets import make_config
    from sga.data.synth.room import make_room
    from sga.data.synth.scenes import scene_graphs

    cfg = make_config("default")
    rooms = [make_room(60_000 + i, "test", seed, cfg, False) for i in range(n)]
    feats = label_features(
        sorted(set().union(*(r.strings() for r in rooms))), seed, cfg
    )
    return [scene_graphs(r, feats, cfg, seed)[0][0] for r in rooms]


PAIRS = [  # (name, graph A, graph B, B<-A or None for a negative)
    ("apartment 7 vs 27", "apt7", "apt27", np.eye(4)),
    ("MP3D partial DSG vs house (mpcat40)", "mp_dsg", "house40", RZ90),
    ("MP3D partial DSG vs house (raw)", "mp_dsg", "house_raw", RZ90),
    ("negative: apartment vs house", "apt27", "house40", None),
    ("negative: MP3D DSG vs apartment", "mp_dsg", "apt27", None),
    ("negative: apartment vs synthetic", "apt27", "synth", None),
    ("negative: MP3D DSG vs synthetic", "mp_dsg", "synth", None),
]


def place(result) -> str:
    """yes / unsure / no of an alignment's same-place answer."""
    s = result.same_place
    return "unsure" if s is None else ("yes" if s else "no")


def run_pair(g, a, b, T_true, trials, aligner, seed) -> dict:
    rng = np.random.default_rng(seed)
    rec = {k: [] for k in ("f1", "raw", "ok", "rre", "rte", "ms")}
    says = {"yes": 0, "unsure": 0, "no": 0}
    for t in range(trials):
        B = g[b] if b != "synth" else g["synth"][t % len(g["synth"])]
        motion = random_yaw_motion(rng)
        A = g[a].transform(motion)
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DataWarning)
            r = align(A, B, aligner)
        rec["ms"].append(1e3 * (time.perf_counter() - t0))
        says[place(r)] += 1
        if T_true is None:
            continue
        truth = T_true @ np.linalg.inv(motion)  # B<-moved A
        gt = label_ground_truth(A, B, truth)
        rec["f1"].append(metrics(r.matches0, gt)["f1"])
        rec["raw"].append(metrics(r.model_matches0, gt)["f1"])
        if r.transformation is None:
            rec["rre"].append(np.inf)
            rec["rte"].append(np.inf)
        else:
            rec["rre"].append(rre_deg(r.transformation, truth))
            rec["rte"].append(rte_m(r.transformation, truth))
        rec["ok"].append(rec["rre"][-1] <= 5.0 and rec["rte"][-1] <= 0.5)
    row = {
        "nodes": f"{g[a].num_nodes} vs {B.num_nodes}",
        "same_place yes/unsure/no": f"{says['yes']}/{says['unsure']}/{says['no']}",
        "time_ms": round(float(np.median(rec["ms"])), 1),
    }
    if T_true is not None:
        row.update(
            f1=round(float(np.mean(rec["f1"])), 3),
            f1_raw=round(float(np.mean(rec["raw"])), 3),
            gt_pairs=int((label_ground_truth(g[a], g[b], T_true) >= 0).sum()),
            pose_ok=f"{int(np.sum(rec['ok']))}/{trials}",
            rre_deg_median=round(float(np.median(rec["rre"])), 2),
            rte_m_median=round(float(np.median(rec["rte"])), 3),
        )
    return row


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ckpt", default=None, help="default: make demo's checkpoint")
    p.add_argument("--zero-shot-only", action="store_true")
    a = p.parse_args(argv)
    if not HYDRA.is_dir():
        print(f"skipped: {HYDRA} is missing (the shared Hydra graphs)")
        return 0
    g = graphs()
    g["synth"] = synthetic_rooms(a.trials, a.seed)
    modes = matcher_modes(a.ckpt, a.zero_shot_only)
    rows = []
    for mode, aligner in modes:
        for name, x, y, T in PAIRS:
            row = {"pair": name, "mode": mode}
            row.update(run_pair(g, x, y, T, a.trials, aligner, a.seed))
            rows.append(row)
            print(row, flush=True)
    save(
        "robot_graphs",
        rows,
        "python bench/bench_robot_graphs.py " + " ".join(argv or sys.argv[1:]),
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
