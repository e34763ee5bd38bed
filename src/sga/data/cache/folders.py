"""A cache folder: the shards of many source files built (or re-edged) under the
folder's writer lock, reusing the complete ones.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path

from sga.data.cache.arrays import CACHE_VERSION, SourceFile
from sga.data.cache.write import _shard_name, convert_file, reedge_shard
from sga.data.durable import (
    atomic_write,
    is_complete,
    tidy_folder,
    writer_lock,
)
from sga.data.errors import DataError
from sga.data.scene_graph import KNN_K, KNN_MAX_DIST


def build_cache(
    sources: Sequence[SourceFile],
    cache_dir: str | os.PathLike,
    scale: float,
    k: int = KNN_K,
    max_dist: float | None = KNN_MAX_DIST,
    progress: bool = True,
) -> list[Path]:
    """Convert `sources` into shards under `cache_dir`; reuse shards already built.

    Returns the shard folders in the order of `sources`. A conversion that was
    interrupted resumes: finished shards are kept, the unfinished one is redone.
    """
    params = {"scale": scale, "k": k, "max_dist": max_dist}
    with _cache_folder(cache_dir) as cache_dir:
        dirs = [cache_dir / _shard_name(src, params) for src in sources]
        _make_missing(
            zip(sources, dirs),
            lambda src, d: convert_file(src, d, scale, k, max_dist, lock=False),
            f"caching {cache_dir.name}",
            "file",
            progress,
        )
        _write_cache_index(cache_dir, params, dirs, sources)
    return dirs


@contextlib.contextmanager
def _cache_folder(cache_dir: str | os.PathLike) -> Iterator[Path]:
    """`cache_dir`, created and held under its writer lock (a second converter
    waits, then reuses), with what a killed conversion left tidied away."""
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    with writer_lock(cache_dir):
        tidy_folder(cache_dir)
        yield cache_dir


def _make_missing(
    jobs: Iterable[tuple[object, Path]],
    make: Callable[[object, Path], None],
    desc: str,
    unit: str,
    progress: bool,
) -> None:
    """`make(source, folder)` for each job whose folder is not complete."""
    todo = [(src, d) for src, d in jobs if not is_complete(d)]
    if todo:
        from tqdm import tqdm

        for src, d in tqdm(
            todo, desc=desc, unit=unit, disable=not progress, leave=False
        ):
            make(src, d)


def _write_cache_index(
    cache_dir: Path, params: dict, dirs: list[Path], sources: Sequence[SourceFile]
) -> None:
    with atomic_write(cache_dir / "index.json", "w") as f:
        json.dump(
            {
                "version": CACHE_VERSION,
                "params": params,
                "shards": [d.name for d in dirs],
                "sources": [str(s.path) for s in sources],
            },
            f,
            indent=1,
        )


def reedge_cache(
    shard_dirs: Sequence[Path],
    cache_dir: str | os.PathLike,
    k: int,
    max_dist: float | None,
    progress: bool = True,
) -> list[Path]:
    """Copies of `shard_dirs` under `cache_dir` with kNN edges `(k, max_dist)`;
    reuses copies already made (named by source, parameters and version)."""
    with _cache_folder(cache_dir) as cache_dir:
        out = [cache_dir / _copy_name(src, k, max_dist) for src in shard_dirs]
        _make_missing(
            zip(shard_dirs, out),
            lambda src, d: reedge_shard(src, d, k, max_dist, lock=False),
            f"re-edging {cache_dir.name}",
            "shard",
            progress,
        )
    return out


def _copy_name(src: Path, k: int, max_dist: float | None) -> str:
    """The re-edged copy's folder name: source, its info.json's mtime, params."""
    try:
        st = (src / "info.json").lstat()
    except OSError as e:
        raise DataError(f"missing ({e.strerror})", path=src / "info.json") from None
    key = json.dumps([str(src.resolve()), int(st.st_mtime), k, max_dist, CACHE_VERSION])
    return f"{src.name}-{hashlib.sha1(key.encode()).hexdigest()[:12]}"
