"""`python -m sga.align A.json B.json`: correspondences and the rigid transform B<-A.

M/N: nodes of graph A (0) / B (1), C: candidate correspondences.

Pipeline (:func:`align`):

1. Matching. ``--zero-shot`` (default): VLM+Bert cosine, the best zero-shot method
   of the paper (:mod:`sga.models.baselines`): the cosine of the concatenated,
   L2-normalised visual and text features; every node of A proposes its `topk`
   most similar nodes of B above `threshold` as candidates. ``--ckpt``:
   ``Aligner.load(ckpt).match(...)`` with the MCF or MNN allocator; its matches and
   each node's `topk` most probable partners (dustbin excluded) are the candidates.
2. Geometric verification (:mod:`sga.geometry.verification`): the largest set
   of candidates whose pairwise centre distances agree within tolerances that
   grow with the objects' sizes (a partly seen object's box centre moves), a
   robust pose (GNC-TLS) fitted to it, each match of step 1 judged against the
   pose (``verified``, ``kept`` or rejected), and the nodes left
   unmatched re-associated to the nearest similar node within tolerance
   (``reassociated``; many-to-one is allowed, as in ScanNet-SG).

With no mutually consistent triple there is no transform: the matches of step 1
are returned unverified (``"verified": false``).

Text features: the models and the zero-shot threshold work in 384-d SBERT space
(all-MiniLM-L6-v2, :func:`sga.data.text.embed_texts`), while the released JSON
maps carry 768-d text embeddings of the label names; graphs whose text dimension
is not the expected one are re-embedded from their names (said on stderr).

The result JSON holds the final matches (ids, indices, score, feature similarity,
residual distance, tolerance, how each was verified), the matcher's own matches
before verification (``model_matches``, with scores and whether each was kept),
the 4x4 transform B<-A, the size of the consistent set and, with ground truth
(``--gt`` / ``--gt-by-id``), accuracy/precision/recall/F1 of both
(``metrics``, ``model_metrics``).
"""

from __future__ import annotations

import argparse
import sys

from sga.data.errors import exit_on_data_error, print_notes
from sga.data.io.options import add_reading_options, label_space, read_graph
from sga.geometry.verification import (
    EXTENT_FACTOR,
    INLIER_THRESHOLD,
    KEEP_SCORE,
    MIN_SIMILARITY,
)

#: the options that go to :func:`sga.pipelines.align_graphs.align` as they are
_ALIGN_OPTIONS = (
    *("allocator", "threshold", "topk", "inlier_threshold", "extent_factor"),
    *("min_similarity", "keep_score", "keep_text", "upright"),
)


def _parser() -> argparse.ArgumentParser:
    """The flags; light imports only, so ``--help`` answers at once."""
    p = argparse.ArgumentParser(
        prog="python -m sga.align",
        description="Match two scene graphs and estimate the rigid transform B<-A.",
    )
    formats = "topology_map.json, Spark-DSG / Hydra (.json, .sparkdsg, ...) or .house"
    p.add_argument("graph_a", help=f"graph A: {formats}")
    p.add_argument("graph_b", help=f"graph B: {formats}")
    add_reading_options(p)
    p.add_argument(
        "--upright",
        action=argparse.BooleanOptionalAction,
        help="the frames share their z (gravity) axis: fit yaw + translation "
        "(default: when both files are mappers' maps, Spark-DSG or .house)",
    )
    p.add_argument(
        "--out-dsg",
        help="also write graph A as Spark-DSG (.json, .dsg.json, .sparkdsg, .bson): "
        "matches in node metadata, the transform in the graph's",
    )
    how = p.add_mutually_exclusive_group()
    how.add_argument("--ckpt", help="checkpoint written by sga.fit")
    how.add_argument(
        "--zero-shot",
        action="store_true",
        help="VLM+Bert cosine, no training (the default without --ckpt)",
    )
    p.add_argument("--allocator", choices=["mcf", "mnn"], default="mcf")
    p.add_argument(
        "--bf16",
        action="store_true",
        help="run the matcher in bfloat16 where that is native (CPUs with AMX or"
        " AVX512-BF16, bf16 GPUs); elsewhere it stays float32, with a note",
    )
    p.add_argument(
        "--threshold",
        type=float,
        help="zero-shot cosine of a candidate (default: the VLM+Bert baseline's)",
    )
    p.add_argument("--topk", type=int, help="candidates per node (default: 3)")
    p.add_argument(
        "--inlier-threshold",
        type=float,
        default=INLIER_THRESHOLD,
        help="verification tolerance of a point-like object (metres)",
    )
    p.add_argument(
        "--extent-factor",
        type=float,
        default=EXTENT_FACTOR,
        help="share of an object's half box diagonal its centre may move",
    )
    p.add_argument("--min-similarity", type=float, default=MIN_SIMILARITY)
    p.add_argument(
        "--keep-score",
        type=float,
        default=KEEP_SCORE,
        help="model matches this confident get twice the room before rejection",
    )
    p.add_argument(
        "--keep-text",
        action="store_true",
        help="zero-shot: do not re-embed non-SBERT text features",
    )
    p.add_argument(
        "--cloud-a",
        help="graph A's point cloud in A's frame: .npy [P,3] / [P,4] (xyz + node "
        "id, 0 = none), .ply or .pcd; refines the pose (needs --cloud-b)",
    )
    p.add_argument("--cloud-b", help="graph B's point cloud in B's frame")
    p.add_argument("--out", required=True, help="result JSON")
    p.add_argument("--png", help="draw the graphs and correspondences")
    gt = p.add_mutually_exclusive_group()
    gt.add_argument("--gt", help="ground truth JSON {id_a: id_b}; others: none")
    gt.add_argument("--gt-by-id", action="store_true", help="equal ids are truth")
    return p


def main(argv: list[str] | None = None) -> int:
    """The command line (see the module docstring); returns the exit status."""
    p = _parser()
    args = p.parse_args(argv)
    if (args.cloud_a is None) != (args.cloud_b is None):
        p.error("--cloud-a and --cloud-b go together")
    if args.bf16 and not args.ckpt:
        p.error("--bf16 runs a checkpoint's matcher in bfloat16: it needs --ckpt")

    from sga.data.io import read_cloud, write_json
    from sga.pipelines.align_graphs import align, option_problem

    options = {k: v for k in _ALIGN_OPTIONS if (v := getattr(args, k)) is not None}
    if why := option_problem(**options):  # a tolerance that means nothing
        p.error("--" + why.replace("_", "-", 1))
    from sga.pipelines.align_report import (
        ground_truth,
        read_pairs,
        summary_line,
        to_json,
        write_alignment_dsg,
    )

    notes: list[str] = []
    with exit_on_data_error("sga.align", notes):
        g0 = read_graph(args.graph_a, args, "a", notes)
        g1 = read_graph(args.graph_b, args, "b", notes)
        pairs = read_pairs(args.gt) if args.gt else None
        gt0 = ground_truth(g0, g1, pairs, args.gt_by_id, args.gt)
        given = [c for c in (args.cloud_a, args.cloud_b) if c]  # both or none
        clouds = [read_cloud(c) for c in given] or [None, None]
        has_gt = args.gt is not None or args.gt_by_id
        aligner = None
        if args.ckpt:
            import torch

            from sga.pipelines.aligner import Aligner

            aligner = Aligner.load(
                args.ckpt, matcher_dtype=torch.bfloat16 if args.bf16 else None
            )
        result = align(
            g0, g1, aligner, notes=notes, cloud0=clouds[0], cloud1=clouds[1], **options
        )
        if args.out_dsg:
            write_alignment_dsg(args.out_dsg, g0, g1, result, label_space(args, "a"))
    print_notes("sga.align", notes)
    doc = to_json(result, g0, g1, gt0 if has_gt else None)
    if args.ckpt:
        doc["checkpoint"] = str(args.ckpt)
    write_json(args.out, doc)
    if args.png:
        from sga.report.viz import save_alignment_figure

        save_alignment_figure(args.png, g0, g1, result, gt0 if has_gt else None)
    print(f"{summary_line(doc)} -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
