"""`python -m sga.relocalize --map MAPS --frames FRAMES`: place frames in prior maps.

The maps are scene-graph files (topology maps, Spark-DSG / Hydra, ``.house``) or
folders of them, or one scene index (``python -m sga.index build``; its folder
holds ``index.json``), searched by its CLS descriptors: ``--ckpt`` and
``--retrieval-ckpt`` are then the index's checkpoints.

The frames come from a folder (one graph file per frame, in name order), a
JSONL file, or stdin (``--frames -``): one frame graph per line in the
topology-map schema, with optional ``odom`` (4x4, the frame's pose in the
previous frame) and ``t`` (:mod:`sga.data.io.frame_streams`). One JSON line per
frame goes to stdout (or ``--out``): the place candidates, the matches, the pose
``T_map_from_frame`` with its covariance and 90 % bounds, ``same_place``,
whether the pose is accepted and where it came from (the frame, the window of
the last frames fused with the odometry, or the odometry alone), and the
latency per stage (:class:`sga.pipelines.relocalizer.Localization`). An
``--out`` file gets whole lines even when the command is killed, one writer at
a time; a file with lines is extended only with ``--append``.

Zero-shot by default; ``--ckpt`` uses a checkpoint's matcher.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path
from typing import Any

from sga.data.errors import exit_on_data_error, print_notes
from sga.data.io.options import add_reading_options, label_space, read_graph

PROG = "python -m sga.relocalize"
MAP_SUFFIXES = (".json", ".sparkdsg", ".bson", ".house")


def _map_files(paths: list[str]) -> list[Path]:
    """Files as given; folders: their scene-graph files, and topology maps below."""
    out: list[Path] = []
    for p in map(Path, paths):
        if not p.is_dir():
            out.append(p)
            continue
        top = sorted(f for f in p.iterdir() if f.suffix in MAP_SUFFIXES)
        out += top + sorted(set(p.rglob("topology_map.json")) - set(top))
    return out


def _name(path: Path) -> str:
    return path.parent.name if path.name == "topology_map.json" else path.stem


def _read_frame(path: Path, args: argparse.Namespace, labels: Any) -> Any:
    """A frame file read as the maps are (label space, layers, vocabulary); its
    reader's notes go to stderr."""
    notes: list[str] = []
    graph = read_graph(str(path), args, None, notes, labels)
    print_notes("sga.relocalize", notes)
    return graph


def _index_map(paths: list[str], p: argparse.ArgumentParser) -> Path | None:
    """The scene index folder among the maps (None: graph files)."""
    found = [Path(m) for m in paths if (Path(m) / "index.json").is_file()]
    if found and len(paths) > 1:
        p.error("a scene index is the only --map: add graphs to it with sga.index")
    return found[0] if found else None


def _index_relocalizer(
    path: Path,
    aligner: Any,
    args: argparse.Namespace,
    p: argparse.ArgumentParser,
    options: dict,
) -> Any:
    """A relocaliser over the scene index at `path` (its two checkpoints)."""
    if aligner is None or not args.retrieval_ckpt:
        p.error("a scene index as the --map needs its --ckpt and --retrieval-ckpt")
    from sga.index import SceneIndex
    from sga.pipelines.relocalizer import Relocalizer
    from sga.pipelines.retrieval_eval import load_retrieval_for

    retrieval = load_retrieval_for(args.retrieval_ckpt, aligner.model)
    return Relocalizer(
        SceneIndex.load(path), None, aligner, retrieval=retrieval, **options
    )


def _stdout_line(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()  # a robot reads each answer as it comes


#: the Relocalizer's options a flag sets, and their smallest values
_LEAST = dict(window=1, min_objects=0, places=1, window_places=0, cache=1, shortlist=0)


def main(argv: list[str] | None = None) -> int:
    """The command line (see the module docstring); returns the exit status."""
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("--map", nargs="+", required=True, help="map files or folders")
    p.add_argument(
        "--frames",
        required=True,
        help="a folder of frame files, a .jsonl file, or - (JSONL on stdin)",
    )
    p.add_argument("--ckpt", help="checkpoint written by sga.fit (default: zero-shot)")
    p.add_argument(
        "--retrieval-ckpt", help="a scene index map's CLS checkpoint (RetrievalModule)"
    )
    p.add_argument("--window", type=int, help="frames fused with odometry (40)")
    p.add_argument("--min-objects", type=int, help="smaller frames use the window (5)")
    p.add_argument("--places", type=int, help="place candidates aligned per frame (3)")
    p.add_argument(
        "--window-places",
        type=int,
        help="the window's places aligned beside the track's map (0; without a "
        "track, at least its best place)",
    )
    p.add_argument(
        "--cache", type=int, help="a scene index's graphs kept in memory (256)"
    )
    p.add_argument(
        "--shortlist",
        type=int,
        help="a scene index's CLS candidates reranked by matching (0: CLS order)",
    )
    p.add_argument("--out", help="write the JSON lines here (default: stdout)")
    p.add_argument(
        "--append", action="store_true", help="add to an --out file that has lines"
    )
    add_reading_options(p, sides="")
    args = p.parse_args(argv)
    for key, least in _LEAST.items():
        if (v := getattr(args, key)) is not None and v < least:
            p.error(f"--{key.replace('_', '-')} must be at least {least}")

    from sga.data.durable import line_log
    from sga.data.io.frame_streams import (
        bounded_lines,
        frames_of_folder,
        frames_of_lines,
    )
    from sga.data.io.json_files import json_safe
    from sga.pipelines.relocalizer import Relocalizer

    notes: list[str] = []
    with exit_on_data_error("sga.relocalize", notes):
        labels = label_space(args)  # parsed once, for the maps and every frame
        aligner = None
        if args.ckpt:
            from sga.pipelines.aligner import Aligner

            aligner = Aligner.load(args.ckpt)
        options = {k: v for k in _LEAST if (v := getattr(args, k)) is not None}
        index = _index_map(args.map, p)
        if index is not None:
            reloc = _index_relocalizer(index, aligner, args, p, options)
        else:
            for key in ("retrieval_ckpt", "cache", "shortlist"):
                if getattr(args, key) is not None:
                    flag = "--" + key.replace("_", "-")
                    p.error(f"{flag} goes with a scene index as the --map")
            files = _map_files(args.map)
            maps = [read_graph(str(f), args, None, notes, labels) for f in files]
            print_notes("sga.relocalize", notes)
            names = [_name(f) for f in files]
            reloc = Relocalizer(maps, names, aligner, **options)
        with contextlib.ExitStack() as files:
            if args.frames == "-":
                frames = frames_of_lines(bounded_lines(sys.stdin.buffer))
            elif Path(args.frames).is_dir():  # with the maps' reading options
                frames = frames_of_folder(
                    args.frames, lambda path: _read_frame(path, args, labels)
                )
            else:
                stream = files.enter_context(open(args.frames, "rb"))
                frames = frames_of_lines(bounded_lines(stream), args.frames)
            if args.out:  # whole lines even when killed, one writer at a time
                write = files.enter_context(line_log(args.out, args.append))
            else:
                write = _stdout_line
            for f in frames:
                answer = reloc.localize(f.graph, f.odom, f.t, f.name)
                write(json.dumps(json_safe(answer.to_json())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
