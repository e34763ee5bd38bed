"""Loading + collating F2S pairs from the native cache (target >= 5,000 pairs/s/core).

Run: `.venv/bin/python bench/bench_loader.py` (uses the default synthetic set).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import median_time, save  # noqa: E402
from sga.data.datamodule import ScanNetSGDataModule  # noqa: E402


def main() -> None:
    torch.set_num_threads(1)
    dm = ScanNetSGDataModule(batch_size=64)
    dm.prepare_data()
    dm.setup("fit")
    ds = dm.datasets["training"][0]
    rng = np.random.default_rng(0)
    rows = []
    for b in (1, 64):
        batches = [rng.integers(0, len(ds), size=b) for _ in range(max(2000 // b, 20))]

        def run(batches=batches) -> None:
            for idx in batches:
                ds.__getitems__(idx)

        t = median_time(run, repeats=5)
        pairs = sum(len(x) for x in batches)
        rows.append(
            {
                "batch": b,
                "pairs/s (1 core)": f"{pairs / t:,.0f}",
                "ms/batch": f"{1e3 * t / len(batches):.2f}",
            }
        )

    loader = dm.train_dataloader()

    def epoch() -> None:
        for _ in loader:
            pass

    t = median_time(epoch, repeats=3)
    rows.append(
        {
            "batch": "DataLoader epoch (64, shuffle, 0 workers)",
            "pairs/s (1 core)": f"{len(ds) / t:,.0f}",
            "ms/batch": f"{1e3 * t / len(loader):.2f}",
        }
    )
    save("loader", rows, "python bench/bench_loader.py")


if __name__ == "__main__":
    main()
