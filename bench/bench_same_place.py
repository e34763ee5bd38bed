"""Precision and recall of `sga.align`'s `same_place` decision (true / unsure / false).

Positives are truly different observations of one place:
- the two Hydra runs of one apartment (7 vs 27 objects, both directions), each
  under `--trials` random yaw motions;
- Hydra's partial DSG of Matterport3D house x8F5xyUWy9e against the house's
  annotation, in mpcat40 and in raw-category names;
- partial rescans of the shared scan scene0000_00 (crops, 1-3 viewpoints, any
  rotation; :func:`sga.geometry.partial.rescan_pair`), with and without visual
  features.

Negatives are graphs of different places: each Hydra graph against the other
house and against synthetic rooms, a rescan view against synthetic rooms, and
synthetic rooms against each other.

Per group and mode (zero-shot; `--ckpt`, default the `make demo` checkpoint):
how often the answer was yes / unsure / no. Overall: precision of "yes" (the
share of yes answers on positives), recall of "yes" on positives, the share of
positives answered "no" (the error the decision must not make on a robot), and
the share of negatives answered "yes".

Run: ``python bench/bench_same_place.py [--trials 5] [--ckpt CKPT]``.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_robot_graphs import (  # noqa: E402
    HYDRA,
    graphs,
    place,
    synthetic_rooms,
)
from common import matcher_modes, save, shared_rescan_source  # noqa: E402
from sga.data.errors import DataWarning  # noqa: E402
from sga.geometry.partial import rescan_pair  # noqa: E402
from sga.geometry.rigid import random_yaw_motion  # noqa: E402
from sga.pipelines.align_graphs import align  # noqa: E402


def fixtures(trials: int, seed: int) -> list[tuple[str, bool, object, object]]:
    """(group, same place?, graph A, graph B) of every calibration pair."""
    g = graphs()
    rooms = synthetic_rooms(2 * trials + 2, seed + 1)
    rng = np.random.default_rng(seed)
    out = []
    for t in range(trials):
        M = random_yaw_motion(rng)
        out += [
            ("apartment 7 vs 27", True, g["apt7"].transform(M), g["apt27"]),
            ("apartment 27 vs 7", True, g["apt27"].transform(M), g["apt7"]),
            (
                "MP3D DSG vs house (mpcat40)",
                True,
                g["mp_dsg"].transform(M),
                g["house40"],
            ),
            ("MP3D DSG vs house (raw)", True, g["mp_dsg"].transform(M), g["house_raw"]),
            ("apartment vs MP3D house", False, g["apt27"].transform(M), g["house40"]),
            ("apartment (7) vs MP3D DSG", False, g["apt7"].transform(M), g["mp_dsg"]),
            ("MP3D DSG vs apartment", False, g["mp_dsg"].transform(M), g["apt27"]),
            ("apartment vs synthetic", False, g["apt27"], rooms[t]),
            ("apartment (7) vs synthetic", False, g["apt7"], rooms[t]),
            ("MP3D DSG vs synthetic", False, g["mp_dsg"], rooms[t]),
            ("synthetic vs synthetic", False, rooms[t], rooms[trials + t]),
        ]
    source = shared_rescan_source(False)
    if source is not None:
        scan, names, _ = source
        for t in range(2 * trials):
            p = rescan_pair(scan.xyz, scan.instance_ids, names, seed, t)
            a, b = p.graph0, p.graph1
            out += [
                ("rescans of scene0000_00", True, a, b),
                (
                    "rescans, no visual features",
                    True,
                    replace(a, vl=None),
                    replace(b, vl=None),
                ),
                ("rescan vs synthetic", False, a, rooms[t % len(rooms)]),
            ]
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ckpt", default=None, help="default: make demo's checkpoint")
    a = p.parse_args(argv)
    if not HYDRA.is_dir():
        print(f"skipped: {HYDRA} is missing (the shared Hydra graphs)")
        return 0
    pairs = fixtures(a.trials, a.seed)
    modes = matcher_modes(a.ckpt, False)
    rows = []
    for mode, aligner in modes:
        groups: dict[str, dict] = {}
        said = {True: [], False: []}
        for group, same, g0, g1 in pairs:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DataWarning)
                r = align(g0, g1, aligner)
            word = place(r)
            row = groups.setdefault(
                group, {"pair": group, "mode": mode, "positive": same,
                        "yes": 0, "unsure": 0, "no": 0}
            )  # fmt: skip
            row[word] += 1
            said[same].append(word)
        rows += list(groups.values())
        pos, neg = np.array(said[True]), np.array(said[False])
        yes = (pos == "yes").sum() + (neg == "yes").sum()
        rows.append(
            {
                "pair": "all",
                "mode": mode,
                "positives": len(pos),
                "negatives": len(neg),
                "precision": round(float((pos == "yes").sum() / max(yes, 1)), 3),
                "recall": round(float((pos == "yes").mean()), 3),
                "positives unsure": round(float((pos == "unsure").mean()), 3),
                "positives no": round(float((pos == "no").mean()), 3),
                "negatives yes": round(float((neg == "yes").mean()), 3),
                "negatives unsure": round(float((neg == "unsure").mean()), 3),
            }
        )
        print(rows[-1], flush=True)
    save(
        "same_place",
        rows,
        "python bench/bench_same_place.py " + " ".join(argv or sys.argv[1:]),
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
