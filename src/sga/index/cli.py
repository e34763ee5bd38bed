"""`python -m sga.index`: a scene-retrieval index of your own scene graphs.

``build``: encode scene-graph files (``topology_map.json`` or Spark-DSG; a folder
is searched for ``topology_map.json``) with an alignment checkpoint (nodes) and
a retrieval checkpoint (CLS) into an index folder; ``--add`` extends an
existing one (under its writer lock, so concurrent adds all land) and
``--overwrite`` replaces one; without either an existing ``--out`` is refused.
``query``: the Top-K stored scenes of a query graph by CLS, then reranked by
node matching (:mod:`sga.index`); the query is read as ``build`` reads the maps
(the same reading flags, text re-embedded to the checkpoint's width)::

    python -m sga.index build --align-ckpt A.ckpt --retrieval-ckpt R.ckpt \\
        --out maps.index maps/
    python -m sga.index query --index maps.index --align-ckpt A.ckpt \\
        --retrieval-ckpt R.ckpt frame.json [--k 20] [--out result.json]
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

from sga.data.durable import occupied, writer_lock
from sga.data.errors import DataError, exit_on_data_error, print_notes
from sga.data.io.options import add_reading_options, label_space, read_graph
from sga.index.format import EF_SEARCH, KINDS

# the models, torch and PyG are imported where a command needs them: --help and
# argument errors answer at once

PROG = "python -m sga.index"
CHUNK = 256  # graph files read and encoded at a time


def _graph_files(paths: Sequence[str]) -> list[Path]:
    """Files as given; folders searched for ``topology_map.json`` (sorted)."""
    out: list[Path] = []
    for p in map(Path, paths):
        out += sorted(p.rglob("topology_map.json")) if p.is_dir() else [p]
    return out


def _scene_name(path: Path) -> str:
    """A stored scene's name: the folder of a ``topology_map.json``, else the
    file name without its suffix."""
    return path.parent.name if path.name == "topology_map.json" else path.stem


def _models(args: argparse.Namespace) -> tuple:
    from sga.pipelines.aligner import Aligner
    from sga.pipelines.retrieval_eval import load_retrieval_for

    aligner = Aligner.load(args.align_ckpt)
    return aligner, load_retrieval_for(args.retrieval_ckpt, aligner.model)


def _build(args: argparse.Namespace) -> dict:
    from sga.index import SceneIndex
    from sga.pipelines.place_maps import index_graphs

    out = Path(args.out)
    if not args.add and not args.overwrite and occupied(out):  # before the models
        raise DataError(
            "exists: pass --overwrite to replace it or --add to extend it", path=out
        )
    aligner, retrieval = _models(args)
    files = _graph_files(args.graphs)
    if not files:
        raise SystemExit(f"{PROG}: error: no scene-graph files in {args.graphs}")
    fresh, first, notes = None, None, []
    labels = label_space(args)  # parsed once, for every file
    for a in range(0, len(files), CHUNK):
        chunk = files[a : a + CHUNK]
        graphs = [read_graph(str(f), args, None, notes, labels) for f in chunk]
        print_notes(PROG, notes)
        for f, g in zip(chunk, graphs, strict=True):  # one set of modalities
            has_vl = g.vl is not None and g.vl.shape[1] > 0
            first = first or (f, has_vl)
            if has_vl != first[1]:
                raise DataError(
                    f"{'has' if has_vl else 'has no'} visual features, "
                    f"while {first[0]} {'has' if first[1] else 'has none'}: an "
                    "index keeps one set of modalities",
                    path=f,
                    field="visual_embedding",
                )
        names = [_scene_name(f) for f in chunk]
        fresh = index_graphs(aligner, retrieval, graphs, names, args.kind, fresh)
        print(f"{PROG}: encoded {min(a + CHUNK, len(files))}/{len(files)}", flush=True)
    if args.add:  # read the index under its lock: concurrent adds all land
        with writer_lock(out):
            index = SceneIndex.load(out)
            index.check_encoder(aligner.model.encoder)
            index.extend(fresh)
            if args.ef_search is not None:
                index.set_ef_search(args.ef_search)
            index.save(out)
    else:
        index = fresh
        if args.ef_search is not None:
            index.set_ef_search(args.ef_search)
        index.save(out, overwrite=True)  # refused above unless --overwrite
    summary = {"index": str(args.out), "scenes": len(index), "kind": index.kind}
    print(json.dumps(summary))
    return summary


def _query(args: argparse.Namespace) -> dict:
    from sga.data.io import write_json
    from sga.data.text import TEXT_DIM
    from sga.index import SceneIndex, rerank
    from sga.pipelines.align_candidates import with_text_dim

    aligner, retrieval = _models(args)
    index = SceneIndex.load(args.index)
    index.check_encoder(aligner.model.encoder)
    index.check_retrieval(retrieval)
    if args.ef_search is not None:
        index.set_ef_search(args.ef_search)
    notes: list[str] = []  # read as build reads the maps
    scene = read_graph(str(args.query), args, None, notes)
    scene = with_text_dim(scene, aligner.dims[1] or TEXT_DIM, "query", notes)
    print_notes(PROG, notes)
    graph = aligner.graph_data(scene)
    res = rerank(
        aligner.model, graph, index, args.method, k=args.k, retrieval_model=retrieval
    )
    names = index.names_of(res["candidates"])
    out = {
        "query": str(args.query),
        "best": res["name"],
        "candidates": [
            {"name": n, "score": float(s)}
            for n, s in sorted(
                zip(names, res["scores"].tolist(), strict=True), key=lambda x: -x[1]
            )
        ],
        "method": args.method,
        "ms": 1e3 * res["time_s"],
        "filter_ms": 1e3 * res["filter_s"],
    }
    if args.out:
        write_json(args.out, out)
    print(json.dumps(out, indent=1))
    return out


def main(argv: Sequence[str] | None = None) -> dict:
    """Build or query a scene index (see the module docstring)."""
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    for name in ("build", "query"):
        p = sub.add_parser(name)
        p.add_argument("--align-ckpt", required=True, help="AlignmentModule")
        p.add_argument("--retrieval-ckpt", required=True, help="RetrievalModule")
    b = sub.choices["build"]
    b.add_argument("graphs", nargs="+", help="scene-graph files or folders")
    b.add_argument("--out", required=True, help="index folder")
    how = b.add_mutually_exclusive_group()
    how.add_argument("--add", action="store_true", help="extend the index at --out")
    how.add_argument(
        "--overwrite", action="store_true", help="replace what is at --out"
    )
    b.add_argument("--kind", default="auto", choices=list(KINDS))
    for p in (b, sub.choices["query"]):
        add_reading_options(p, sides="")
        p.add_argument(
            "--ef-search",
            type=int,
            default=None,
            help="HNSW candidates kept per query (stored by build; default "
            f"{EF_SEARCH}: more is slower and finds more of the exact Top-K)",
        )
    q = sub.choices["query"]
    q.add_argument("query", help="the query scene graph")
    q.add_argument("--index", required=True)
    q.add_argument("--k", type=int, default=20, help="CLS candidates reranked")
    q.add_argument("--method", default="weighted", choices=["weighted", "direct"])
    q.add_argument("--out", default=None, help="write the result JSON here")
    args = ap.parse_args(argv)
    with exit_on_data_error(PROG):
        return _build(args) if args.command == "build" else _query(args)
