"""The paper-size synthetic ScanNet-SG (`--preset paper`) in the compact layout:
pair counts, wall time, peak memory and disk of its generation, and loading
speed from its shards (targets: <= 30 min and <= 5 GB on two cores, >= 5,000
F2S pairs/s/core).

Run: `python bench/bench_synth_paper.py` (about half an hour on two cores; the
set is written to the DataModule's synthetic root, `.cache/sga/synth-paper-seed0`,
where `--data.synth_preset paper` then finds it; a set already there is deleted
first, to time a generation from nothing). `--scenes TRAIN VAL TEST`
measures a smaller sample instead (not written to the cache); `--loading-only`
measures loading from the set a full run left. Peak memory is the
largest sum of the resident sets of this process and its workers, sampled every
0.2 s from /proc (Linux).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import median_time, save  # noqa: E402
from sga.data.cache import PairCache, is_compact, read_compact_index  # noqa: E402
from sga.data.datamodule import ScanNetSGDataModule  # noqa: E402
from sga.data.synth import generate  # noqa: E402

PAPER_F2S_TRAIN = 557_000  # the paper's ScanNet-SG-509 training pairs


def _tree_rss(root: int) -> int:
    """Resident bytes of process `root` and all its descendants."""
    parent: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parent[int(d.name)] = int(
                    (d / "stat").read_text().rsplit(")", 1)[1].split()[1]
                )
            except (OSError, IndexError, ValueError):
                continue
    tree, todo = {root}, [root]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p and c not in tree]
        tree.update(kids)
        todo += kids
    total = 0
    for p in tree:
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1]) * 1024
        except OSError:
            continue
    return total


def _own_rss() -> tuple[int, int]:
    """(private, file-backed) resident bytes of this process (RssAnon, RssFile)."""
    got = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        key, _, rest = line.partition(":")
        if key in ("RssAnon", "RssFile"):
            got[key] = int(rest.split()[0]) * 1024
    return got.get("RssAnon", 0), got.get("RssFile", 0)


class PeakRSS:
    """Samples :func:`_tree_rss` of this process in a thread while open."""

    def __init__(self, every: float = 0.2) -> None:
        self.every, self.peak = every, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, _tree_rss(os.getpid()))
            self._stop.wait(self.every)

    def __enter__(self) -> PeakRSS:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def _disk(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file())


def _counts(root: Path) -> dict[str, dict[str, int]]:
    """Pairs per split and group, from the shards' info.json."""
    _, by_split = read_compact_index(root)
    out: dict[str, dict[str, int]] = {}
    for split, rows in by_split.items():
        for d, _, group in rows:
            n = json.loads((d / "info.json").read_text())["pairs"]
            out.setdefault(split, {}).setdefault(group, 0)
            out[split][group] += n
    return out


def _loading(root: Path) -> list[dict]:
    """F2S training pairs per second on one core, straight from the shards."""
    import torch

    torch.set_num_threads(1)
    _, by_split = read_compact_index(root)
    dirs = [d for d, task, g in by_split["training"] if g in ("self", "cross")]
    anon0, file0 = _own_rss()
    cache = PairCache(dirs)
    anon1, file1 = _own_rss()
    rng = np.random.default_rng(0)
    rows = [
        {
            "what": f"memory of the opened F2S training cache ({len(dirs)} shards)",
            "value": f"{(anon1 - anon0) / 2**20:,.0f} MiB private; the mapped VL "
            f"files add {(file1 - file0) / 2**20:,.0f} MiB of page cache (shared, "
            "reclaimable; the finiteness check reads them once)",
        }
    ]
    for b in (1, 64):
        batches = [
            rng.integers(0, len(cache), size=b) for _ in range(max(2000 // b, 20))
        ]

        def run(batches: list[np.ndarray] = batches) -> None:
            for idx in batches:
                cache.batch(idx)

        t = median_time(run, repeats=5)
        n = sum(len(x) for x in batches)
        rows.append(
            {
                "what": f"loading, random batches of {b} (1 core)",
                "value": f"{n / t:,.0f} F2S pairs/s",
            }
        )
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scenes", type=int, nargs=3, metavar=("TRAIN", "VAL", "TEST"))
    p.add_argument(
        "--loading-only",
        action="store_true",
        help="only measure loading from the set an earlier run generated",
    )
    a = p.parse_args()
    if a.loading_only:
        root = ScanNetSGDataModule(synth_preset="paper", synth_seed=a.seed).data_root
        if not is_compact(root):
            sys.exit(f"{root} holds no compact set: run without --loading-only first")
        cmd = "python bench/bench_synth_paper.py --loading-only"
        save("synth_paper_loading", _loading(root), cmd)
        return
    over = {}
    if a.scenes:
        over = dict(n_train=a.scenes[0], n_val=a.scenes[1], n_test=a.scenes[2])
        tmp = Path(tempfile.mkdtemp())
        out = tmp / "paper-sample"
    else:
        dm = ScanNetSGDataModule(synth_preset="paper", synth_seed=a.seed)
        out = dm.data_root
        if out.exists():
            shutil.rmtree(out)  # measure a generation from nothing
    t = time.perf_counter()
    with PeakRSS() as peak:
        generate(
            out,
            seed=a.seed,
            preset="paper",
            layout="compact",
            workers=a.workers,
            progress=False,
            **over,
        )
    wall = time.perf_counter() - t
    counts = _counts(out)
    train = counts.get("training", {})
    f2s = train.get("self", 0) + train.get("cross", 0)
    disk = _disk(out)
    n_all = sum(sum(g.values()) for g in counts.values())
    scenes = over.get("n_train", 560), over.get("n_val", 40), over.get("n_test", 106)
    rows = [
        {"what": "scenes (train / val / test)", "value": " / ".join(map(str, scenes))},
        {
            "what": "F2S training pairs (self + cross)",
            "value": f"{f2s:,} ({train.get('self', 0):,} + {train.get('cross', 0):,};"
            f" paper {PAPER_F2S_TRAIN:,})",
        },
        *(
            {
                "what": f"{split} pairs by group",
                "value": ", ".join(f"{g} {n:,}" for g, n in groups.items()),
            }
            for split, groups in counts.items()
            if split != "training"
        ),
        {"what": "S2S training pairs", "value": f"{train.get('subscan', 0):,}"},
        {
            "what": f"generation wall time ({a.workers} workers)",
            "value": f"{wall / 60:.1f} min",
        },
        {
            "what": "peak memory (all processes)",
            "value": f"{peak.peak / 2**30:.2f} GiB",
        },
        {
            "what": "disk",
            "value": f"{disk / 2**30:.2f} GiB ({disk / max(n_all, 1) / 1e3:.2f} kB "
            "per pair)",
        },
        *_loading(out),
    ]
    cmd = "python bench/bench_synth_paper.py"
    if a.scenes:
        cmd += " --scenes " + " ".join(map(str, a.scenes))
        shutil.rmtree(out.parent)
    save("synth_paper" if not a.scenes else "synth_paper_sample", rows, cmd)


if __name__ == "__main__":
    main()
