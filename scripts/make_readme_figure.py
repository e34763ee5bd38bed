"""The README's picture: a synthetic frame graph aligned zero-shot to its scan.

Run ``python scripts/make_readme_figure.py [--out docs/img/alignment.png]``. It
uses the default synthetic preset (what `make demo` trains on; generated into
the cache on first use), the first F2S test pair of the self-scan group whose
frame has at least :data:`MIN_NODES` objects, and ``sga.align``'s own pipeline
and figure (:func:`sga.report.viz.save_alignment_figure`).
"""

from __future__ import annotations

import argparse

from sga.data.datamodule import ScanNetSGDataModule
from sga.data.pair import graphs_from_pair
from sga.pipelines.align_graphs import align
from sga.report.viz import save_alignment_figure

MIN_NODES = 8  # objects in the frame graph drawn


def main(argv: list[str] | None = None) -> None:
    """Write the figure."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="docs/img/alignment.png")
    args = p.parse_args(argv)
    dm = ScanNetSGDataModule(synth_preset="default", task="f2s")
    dm.prepare_data()
    dm.setup("test")
    loader = next(ld for ld in dm.test_dataloader() if "self" in ld.dataset.name)
    ds = loader.dataset
    i = next(i for i in range(len(ds)) if ds[i].pos0.shape[0] >= MIN_NODES)
    g0, g1, gt0 = graphs_from_pair(ds[i])
    result = align(g0, g1)
    save_alignment_figure(args.out, g0, g1, result, gt0.numpy())
    print(f"wrote {args.out}: {int((result.matches0 >= 0).sum())} matches")


if __name__ == "__main__":
    main()
