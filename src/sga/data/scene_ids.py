"""ScanNet scene names as ids: scans, rooms, and the database rows of a retrieval."""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence
from typing import Literal

import torch
from torch import Tensor

_SCAN = re.compile(r"^scene(\d{4})_(\d{2})$")


def room_of(scene: str) -> str:
    """The room of a ScanNet scan name: "scene0000_01" -> "scene0000"."""
    head, sep, tail = scene.rpartition("_")
    return head if sep and tail.isdigit() else scene


def scene_ids(names: Sequence[str], level: Literal["scan", "room"] = "scan") -> Tensor:
    """Integer ids `[B]` of scene names (equal names <-> equal ids).

    ScanNet names keep their order: "sceneRRRR_SS" -> RRRR * 100 + SS (scan) or
    RRRR (room), so the smallest scan id of a room is its `_00` scan. Other names
    get a hash >= 2**40 (stable across processes and runs, so DDP can gather them).
    With ``level="room"`` every scan of a room gets the room's id.
    """
    out = []
    for n in names:
        m = _SCAN.match(n)
        if m is not None:
            room, scan = int(m[1]), int(m[2])
            out.append(room if level == "room" else room * 100 + scan)
            continue
        key = room_of(n) if level == "room" else n
        h = int.from_bytes(hashlib.sha1(key.encode()).digest()[:7], "little")
        out.append(2**40 + h)
    return torch.tensor(out, dtype=torch.long)


def database_rows(scan: Tensor, key: Tensor) -> tuple[Tensor, Tensor]:
    """Which pairs give the database, one entry per scene `key`.

    Each key (a scan, or a room with ``level="room"``) is represented by the graph
    of its smallest scan id (a room by its `_00` scan), taken from the first pair
    that holds it, so there is exactly one correct entry per query, as in the
    paper ("each scene's graph is one entry of the database").

    Args:
        scan: `[P]` scan ids of the pairs' graph 1 (:func:`scene_ids`, "scan").
        key: `[P]` scene ids at the retrieval level.

    Returns:
        `rows` `[T]` (pair index of each database entry) and `target` `[P]` (the
        database entry of each pair's query).
    """
    keys, target = torch.unique(key, return_inverse=True)
    t, p = keys.numel(), key.numel()
    big = torch.full((t,), torch.iinfo(torch.long).max, device=key.device)
    rep = big.scatter_reduce(0, target, scan, "amin")  # [T] representative scan
    idx = torch.arange(p, device=key.device)
    cand = torch.where(scan == rep[target], idx, p)
    rows = torch.full((t,), p, device=key.device).scatter_reduce(
        0, target, cand, "amin"
    )
    return rows, target
