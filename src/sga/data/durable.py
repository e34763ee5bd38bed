"""Crash-safe writers: atomic files, folder replacement with a journal, writer locks.

Every sga writer of a file or folder goes through this module (SECURITY.md,
"Writers"). The promise: a process killed at any point leaves the target holding
either its complete old content or its complete new content, and the next writer
or reader finishes or undoes the interrupted step and says which.

A folder `P` is replaced in these steps (:func:`replace_folder`):

1. the new content is built in ``.P.tmp-<random>`` beside `P`; its files and the
   folder are fsynced, and the completion marker ``.complete`` is written last;
2. a journal ``.P.swap`` names the new folder and the place the old one goes;
3. `P` is renamed to ``.P.old-<random>``, the new folder is renamed to `P`;
4. the journal is removed, then the old folder.

:func:`recover` reads a journal left by a kill and rolls the swap forward (the
new folder was complete before the journal was written) or back. Writers of one
target hold its advisory lock ``.P.lock`` (:func:`writer_lock`, ``filelock``), so
a second writer waits for the first, and a temporary folder is removed only by
the holder of its target's lock: never because a PID looks dead.
"""

from __future__ import annotations

import json
import logging
import os
import re
import secrets
import shutil
import stat
import sys
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from filelock import FileLock, Timeout

from sga.data.errors import DataError
from sga.data.safe_files import read_bytes

COMPLETE = ".complete"  # the marker a finished folder holds, written last
LOCK_TIMEOUT = 3600.0  # seconds a writer waits for another writer of its target
LOCK_NOTICE_S = 1.0  # a writer still waiting after this long says why


def _temporaries(name: str) -> re.Pattern:
    """What this module leaves beside a target named by the regex `name` under
    a temporary name: folders being built or put aside (.<name>.tmp-<r>,
    .<name>.old-<r>) and atomic_write's files for it or its journal
    (.<name>.<r>.tmp, ..<name>.swap.<r>.tmp)."""
    return re.compile(
        rf"\.{name}\.(?:tmp|old)-[A-Za-z0-9_]+"
        rf"|\.\.?{name}(?:\.swap)?\.[A-Za-z0-9_]+\.tmp"
    )


_TEMPORARY = _temporaries(".+")  # those of any target
_log = logging.getLogger("sga.durable")
_locks: dict[tuple[int, str], FileLock] = {}  # (pid, lock file): re-entrant
_locks_guard = threading.Lock()


# ---------------------------------------------------------------------------
# files


def fsync_dir(path: str | os.PathLike) -> None:
    """Make the entries of folder `path` (renames, new files) durable."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # a platform that cannot open folders (Windows)
        return
    try:
        os.fsync(fd)
    except OSError:  # a filesystem that cannot sync folders
        pass
    finally:
        os.close(fd)


def fsync_tree(path: str | os.PathLike) -> None:
    """fsync every file and folder under `path` (bottom-up), and `path` itself."""
    for root, _dirs, files in os.walk(path, topdown=False):
        for name in files:
            p = os.path.join(root, name)
            if os.path.islink(p):
                continue
            fd = os.open(p, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        fsync_dir(root)


def file_mode(path: str | os.PathLike) -> int:
    """The permissions a replacement of `path` gets: those of the file it
    replaces, or those of a new file under this process's umask (``0o666 &
    ~umask``), never a temporary file's private ``0o600``."""
    try:
        return stat.S_IMODE(os.stat(path).st_mode)
    except FileNotFoundError:
        return 0o666 & ~_umask()


def _umask() -> int:
    """This process's umask, read without setting it where Linux tells it (a
    set-and-restore would leave other threads' files world-writable meanwhile)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o077)  # elsewhere: briefly the strictest, never looser
    os.umask(mask)
    return mask


@contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb") -> Iterator[Any]:
    """Open a temporary file beside `path`; fsync it and rename it over `path`
    only on success (then fsync the folder).

    An interrupted job therefore never leaves a half-written file under the real
    name: either the old file (or nothing) or the complete new one is there.
    The new file keeps the old one's permissions (:func:`file_mode`).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            os.fchmod(f.fileno(), file_mode(path))
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    fsync_dir(path.parent)


# ---------------------------------------------------------------------------
# locks


def lock_path(target: str | os.PathLike) -> Path:
    """The lock file of `target`: ``.<name>.lock`` beside it (it outlives every
    replacement of `target`)."""
    target = Path(target)
    return target.parent / f".{target.name}.lock"


@contextmanager
def writer_lock(
    target: str | os.PathLike, timeout: float | None = None
) -> Iterator[None]:
    """Hold the advisory writer lock of `target` (re-entrant in one process).

    A second process waits up to `timeout` seconds (None: :data:`LOCK_TIMEOUT`),
    saying on stderr what it waits for after :data:`LOCK_NOTICE_S`.

    Raises:
        DataError: naming the lock file when it is still held after `timeout`.
    """
    target = Path(target)
    timeout = LOCK_TIMEOUT if timeout is None else timeout
    target.parent.mkdir(parents=True, exist_ok=True)
    path = lock_path(target)
    key = (os.getpid(), os.path.abspath(path))  # a forked child needs its own
    with _locks_guard:
        lock = _locks.get(key)
        if lock is None:
            lock = _locks[key] = FileLock(key[1], thread_local=False)
    try:
        lock.acquire(timeout=min(timeout, LOCK_NOTICE_S))
    except Timeout:
        print(
            f"sga: waiting for another process writing {target} "
            f"(lock {path}, at most {timeout:.0f} s)",
            file=sys.stderr,
            flush=True,
        )
        try:
            lock.acquire(timeout=max(0.0, timeout - LOCK_NOTICE_S))
        except Timeout:
            raise DataError(
                f"another process is writing it (lock {path} held for more than "
                f"{timeout:.0f} s); wait for it or stop it",
                path=target,
            ) from None
    try:
        yield
    finally:
        lock.release()


@contextmanager
def line_log(path: str | os.PathLike, append: bool = False) -> Iterator[Any]:
    """Hold `path` as a log of lines that a killed writer leaves whole: yields
    ``write(line)``, which appends `line` and a newline in one ``write`` call
    (a kill lands between lines, never inside one).

    The file's writer lock is held throughout, so two writers of one log do not
    interleave. An existing non-empty file is kept and extended only with
    `append`; a last line that an earlier writer left without its newline gets
    one first.

    Raises:
        DataError: `path` holds lines and `append` is false, or its lock is held.
    """
    path = Path(path)
    with writer_lock(path):
        if path.is_symlink() or (path.exists() and not path.is_file()):
            raise DataError("not a regular file", path=path)
        size = path.stat().st_size if path.exists() else 0
        if size and not append:
            raise DataError(
                "holds the lines of an earlier run; pass --append to add to it "
                "or choose another file",
                path=path,
            )
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        try:
            if size:
                with open(path, "rb") as f:
                    f.seek(size - 1)
                    if f.read(1) != b"\n":
                        os.write(fd, b"\n")

            def write(line: str) -> None:
                data = memoryview((line.rstrip("\n") + "\n").encode())
                while data:  # a regular file takes it in one call but for ENOSPC
                    data = data[os.write(fd, data) :]

            yield write
            os.fsync(fd)
        finally:
            os.close(fd)


# ---------------------------------------------------------------------------
# folders


def occupied(path: str | os.PathLike) -> bool:
    """Whether `path` exists and is not an empty folder (a writer asks for
    ``overwrite`` before it replaces such a path)."""
    path = Path(path)
    if not (path.exists() or path.is_symlink()):
        return False
    return not path.is_dir() or any(path.iterdir())


def is_complete(folder: str | os.PathLike) -> bool:
    """Whether `folder` is a real folder that a finished writer left (its
    :data:`COMPLETE` marker is there)."""
    folder = Path(folder)
    return folder.is_dir() and not folder.is_symlink() and (folder / COMPLETE).is_file()


def _journal(target: Path) -> Path:
    return target.parent / f".{target.name}.swap"


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def _swap(target: Path, new: Path) -> None:
    """Steps 2-4 of the module docstring: journal, renames, cleanup."""
    parent = target.parent
    old = parent / f".{target.name}.old-{secrets.token_hex(6)}"
    with atomic_write(_journal(target), "w") as f:
        json.dump({"new": new.name, "old": old.name}, f)
    _finish(target, new, old)


def _finish(target: Path, new: Path, old: Path) -> None:
    """Complete a journalled swap from whatever step it reached."""
    parent = target.parent
    if new.exists():
        if target.exists() or target.is_symlink():
            os.rename(target, old)
            fsync_dir(parent)
        os.rename(new, target)
        fsync_dir(parent)
    _journal(target).unlink()
    fsync_dir(parent)
    if old.exists() or old.is_symlink():
        _remove(old)


def recover(target: str | os.PathLike) -> str | None:
    """Finish or undo a swap of `target` that a kill interrupted (call it holding
    :func:`writer_lock`): "rolled forward" when the new content is in place,
    "rolled back" when the old content was put back, None when there was nothing
    to do. Logs what it did on the ``sga.durable`` logger.

    Raises:
        DataError: naming the journal when it is not one that sga wrote.
    """
    target = Path(target)
    journal = _journal(target)
    if not journal.exists():
        return None
    try:
        doc = json.loads(read_bytes(journal, 1 << 12, what="swap journal"))
        names = [doc["new"], doc["old"]]
    except DataError:
        raise
    except (OSError, ValueError, TypeError, KeyError):
        raise DataError("not a swap journal that sga wrote", path=journal) from None
    prefix = f".{target.name}."
    if not all(
        isinstance(n, str) and n.startswith(prefix) and Path(n).name == n for n in names
    ):
        raise DataError("names a folder that is not this target's", path=journal)
    new, old = (target.parent / n for n in names)
    if new.exists() and not is_complete(new):  # cannot happen from sga: undo
        _remove(new)
    if new.exists() or is_complete(target):  # the new content is whole
        what = "rolled forward"
    elif old.exists():
        if target.exists() or target.is_symlink():
            _remove(target)
        os.rename(old, target)
        fsync_dir(target.parent)
        what = "rolled back"
    else:
        raise DataError(
            "neither the old nor the new folder of an interrupted swap is left",
            path=journal,
        )
    _finish(target, new, old)
    _log.warning("%s: an interrupted replacement was %s", target, what)
    return what


def remove_stale_temporaries(target: str | os.PathLike) -> list[Path]:
    """Remove the ``.<name>.tmp-*`` and ``.<name>.old-*`` entries beside `target`
    (and the temporary files of :func:`atomic_write` for it and its journal)
    that killed writers left (call it holding :func:`writer_lock` of `target`:
    only the lock's holder may have a live one); returns them."""
    target = Path(target)
    removed = []
    if not target.parent.is_dir():
        return removed
    own = _temporaries(re.escape(target.name))
    for p in target.parent.iterdir():
        if own.fullmatch(p.name):
            _remove(p)
            removed.append(p)
    return removed


def recover_for_reading(target: str | os.PathLike) -> str | None:
    """What a reader of `target` calls first: when a kill interrupted a swap of
    it, :func:`recover` it under its writer lock (a live writer is waited for:
    a swap takes milliseconds); else nothing, without touching the lock."""
    target = Path(target)
    if not _journal(target).exists():
        return None
    with writer_lock(target):
        return recover(target)


def tidy_folder(folder: str | os.PathLike) -> list[str]:
    """:func:`recover` and :func:`remove_stale_temporaries` for every child of
    `folder` that has a journal or temporaries (call it holding the lock that
    covers `folder`); returns what :func:`recover` said of each."""
    folder = Path(folder)
    said = []
    if not folder.is_dir():
        return said
    for j in sorted(folder.glob(".*.swap")):
        what = recover(folder / j.name[1 : -len(".swap")])
        if what:
            said.append(f"{j.name[1 : -len('.swap')]}: {what}")
    for p in sorted(folder.iterdir()):
        if _TEMPORARY.fullmatch(p.name):
            _remove(p)
    return said


@contextmanager
def replace_folder(
    target: str | os.PathLike, lock: bool = True, timeout: float | None = None
) -> Iterator[Path]:
    """Build the folder that replaces `target`: yields an empty temporary folder
    beside it; on success its content becomes `target` (module docstring), on any
    failure the temporary folder is removed and `target` is left as it was.

    Args:
        target: the folder to create or replace.
        lock: hold `target`'s :func:`writer_lock` throughout (False: the caller
            holds a lock that covers `target`).
        timeout: seconds to wait for that lock (None: :data:`LOCK_TIMEOUT`).
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    with writer_lock(target, timeout) if lock else _nothing():
        recover(target)
        remove_stale_temporaries(target)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
        try:
            yield tmp
            (tmp / COMPLETE).touch()
            fsync_tree(tmp)
            fsync_dir(target.parent)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        _swap(target, tmp)


@contextmanager
def _nothing() -> Iterator[None]:
    yield
