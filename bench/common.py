"""Shared helpers of the bench scripts: machine info, timing, result files."""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

# result files; SGA_BENCH_RESULTS points elsewhere (e.g. a dry run of the GPU recipe)
RESULTS = Path(
    os.environ.get("SGA_BENCH_RESULTS", Path(__file__).resolve().parent / "results")
)


def machine() -> dict[str, str | int]:
    """What the numbers were measured on."""
    import torch

    from sga.hardware import bf16_support

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count() or 0,
        "python": sys.version.split()[0],
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else "",
        "bf16": bf16_support("cpu")[1],
    }


def median_time(fn: Callable[[], object], repeats: int = 5, warmup: int = 1) -> float:
    """Median wall time of `fn()` in seconds over `repeats` runs after `warmup`."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


ROOT = Path(__file__).resolve().parents[1]  # the repository
DEMO_CKPT = ROOT / "runs/demo/version_0/checkpoints/last.ckpt"


def matcher_modes(ckpt: str | None, zero_shot_only: bool = False) -> list[tuple]:
    """``(name, aligner)`` of the modes a bench compares: zero-shot (None), then
    the checkpoint `ckpt` (default: the `make demo` one) when it exists."""
    modes: list[tuple] = [("zero-shot", None)]
    path = Path(ckpt) if ckpt else DEMO_CKPT
    if zero_shot_only:
        return modes
    if not path.is_file():
        print(f"no checkpoint at {path} (run make demo): zero-shot only")
        return modes
    from sga.pipelines.aligner import Aligner

    return [*modes, (f"checkpoint {path.name}", Aligner.load(path))]


def save(topic: str, rows: list[dict], command: str) -> None:
    """Write `results/<topic>.json` and print the rows as a Markdown table."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    doc = {
        "topic": topic,
        "command": command,
        "machine": machine(),
        "rows": rows,
        "date": time.strftime("%Y-%m-%d"),
    }
    (RESULTS / f"{topic}.json").write_text(json.dumps(doc, indent=1))
    if rows:
        keys = list(dict.fromkeys(k for r in rows for k in r))  # every row's
        print("| " + " | ".join(keys) + " |")
        print("|" + "---|" * len(keys))
        for r in rows:
            print("| " + " | ".join(str(r.get(k, "")) for k in keys) + " |")


SHARED_SCANS = Path(__file__).resolve().parents[2] / "shared/data/scannet/scans"


def shared_rescan_source(second: bool = False):
    """The shared scan scene0000_00 with its instance names, and with `second`
    scene0000_01 registered and associated onto it
    (:func:`sga.geometry.partial.second_scan`): `(scan, names, second | None)`,
    or None (said on stdout) when the shared scans are missing."""
    from sga.geometry.labels import instance_names
    from sga.geometry.partial import second_scan
    from sga.geometry.scannet import load_scan

    first, other = SHARED_SCANS / "scene0000_00", SHARED_SCANS / "scene0000_01"
    for d in (first, other) if second else (first,):
        if not d.is_dir():
            print(f"skipped: {d} is missing (the shared ScanNet scans)")
            return None
    scan = load_scan(first)
    names = instance_names(scan.instance_ids, scan.sem_labels)
    if not second:
        return scan, names, None
    o = load_scan(other)
    s = second_scan(
        scan.xyz, scan.instance_ids, names,
        o.xyz, o.instance_ids, instance_names(o.instance_ids, o.sem_labels),
    )  # fmt: skip
    print(
        f"scene0000_01 -> scene0000_00: fitness {s.fitness:.3f}, "
        f"{s.associated} instances associated"
    )
    return scan, names, s
