"""ScanNet-SG pairs as a LightningDataModule (released layout or synthetic default)."""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import lightning as L
import numpy as np
import torch
from lightning.pytorch.utilities import rank_zero_warn
from torch.utils.data import DataLoader, Dataset, Sampler

from sga.data.cache import (
    PairCache,
    SourceFile,
    build_cache,
    is_compact,
    read_compact_index,
    reedge_cache,
)
from sga.data.errors import DataError
from sga.data.io import PICKLE_NAME, SPLITS, read_meta_data
from sga.data.scene_graph import KNN_K, KNN_MAX_DIST
from sga.data.synth import generate
from sga.data.synth.presets import PRESET_LAYOUT

TRAINING_TASKS = ("f2s", "s2s", "all")  # what a DataModule trains on ("all": both)

_KIND = {
    "self": ("f2s", "self"),
    "cross": ("f2s", "cross"),
    "subscan": ("s2s", "subscan"),
}
TEST_SCENE_START = 600  # paper: scenes 0-599 train, 600-705 test


def default_cache_dir() -> Path:
    """`$SGA_CACHE_DIR`, else `./.cache/sga`."""
    return Path(os.environ.get("SGA_CACHE_DIR", Path.cwd() / ".cache" / "sga"))


def discover(
    root: str | os.PathLike, val_fraction: float = 0.1
) -> dict[str, list[SourceFile]]:
    """Find the released pair pickles under `root`, by split.

    Layout: `pkl/<split>/data_list_<kind>_matching_<A>_<B>.pkl` with split in
    training/validation/test, plus `pkl_open_vocab/<split>/...` for the
    open-vocabulary group. A flat `pkl/` (no split folders, like the released
    subsets) is split by scene number A (>= 600 is test, as in the paper) and a
    deterministic `val_fraction` of the training scenes becomes validation.
    """
    root = Path(root)
    if not (root / "pkl").is_dir():
        raise DataError("no pkl/ folder: not a ScanNet-SG dataset root", path=root)
    out: dict[str, list[SourceFile]] = {s: [] for s in SPLITS}
    for folder, open_vocab in ((root / "pkl", False), (root / "pkl_open_vocab", True)):
        if not folder.is_dir():
            continue
        split_dirs = [folder / s for s in SPLITS if (folder / s).is_dir()]
        files = (
            [(d.name, p) for d in split_dirs for p in sorted(d.glob("*.pkl"))]
            if split_dirs
            else [(None, p) for p in sorted(folder.glob("*.pkl"))]
        )
        for split, p in files:
            m = PICKLE_NAME.search(p.name)
            if m is None or m["kind"] not in _KIND:
                raise DataError(
                    "unexpected file name (want data_list_<self|cross|"
                    "subscan>_matching_<A>_<B>.pkl)",
                    path=p,
                )
            task, group = _KIND[m["kind"]]
            if open_vocab:
                group = "open_vocab"
            if split is None:
                scene = int(m["a"])
                if scene >= TEST_SCENE_START:
                    split = "test"
                else:
                    h = int(hashlib.sha1(str(scene).encode()).hexdigest(), 16)
                    split = (
                        "validation" if (h % 1000) < val_fraction * 1000 else "training"
                    )
            out[split].append(SourceFile(p, task, group))
    return out


class EpochShuffle(Sampler[int]):
    """Random order that depends only on (seed, epoch), so a resumed run sees the
    same order as an uninterrupted one. Lightning calls `set_epoch` each epoch."""

    def __init__(self, n: int, seed: int = 0) -> None:
        self.n, self.seed, self.epoch = n, seed, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.n

    def __iter__(self):  # noqa: ANN204
        g = torch.Generator()
        g.manual_seed(self.seed * 1_000_003 + self.epoch)
        return iter(torch.randperm(self.n, generator=g).tolist())


def _unwrap(batch):  # noqa: ANN001, ANN202 (module level: picklable for workers)
    return batch


class PairDataset(Dataset):
    """Pairs of one split and group; `__getitems__` collates whole batches at once.

    Args:
        cache: the converted pairs.
        name: the group ("train" for the training set).
        indices: the pairs of `cache` this dataset holds, in order; None = all.
    """

    def __init__(
        self, cache: PairCache, name: str, indices: np.ndarray | None = None
    ) -> None:
        self.cache = cache
        self.name = name
        self.indices = None if indices is None else np.asarray(indices, np.int64)

    def __len__(self) -> int:
        return len(self.cache) if self.indices is None else len(self.indices)

    def _index(self, index: np.ndarray) -> np.ndarray:
        return index if self.indices is None else self.indices[index]

    def __getitem__(self, i: int):  # noqa: ANN204
        return self.cache.get(int(self._index(np.array([i]))[0]))

    def __getitems__(self, index: Sequence[int]):  # noqa: ANN204
        return self.cache.batch(self._index(np.asarray(index, dtype=np.int64)))


class ScanNetSGDataModule(L.LightningDataModule):
    """ScanNet-SG F2S / S2S pairs as :class:`~sga.data.GraphPair` batches.

    Args:
        root: dataset root in the released layout, or a set stored as shards
            (`shards/index.json`, the generator's compact layout); None
            generates the synthetic ScanNet-SG once into the cache folder.
        task: "f2s" (frame-to-scan), "s2s" (subscan-to-subscan) or "all".
        batch_size: pairs per batch.
        num_workers: DataLoader worker processes.
        persistent_workers: keep workers between epochs (needs num_workers > 0).
        pin_memory: pin host memory for faster GPU transfer.
        k: neighbours per node of the kNN edges.
        max_dist: longest kNN edge in metres (None: no limit).
        vl_dim: expected vision-language feature dimension (checked in setup).
        text_dim: expected text feature dimension (checked in setup).
        cache_dir: where converted shards (and synthetic data) go; default
            `$SGA_CACHE_DIR` or `./.cache/sga`.
        synth_preset: size of the synthetic dataset when `root` is None.
        synth_layout: its layout, "released" or "compact" (native shards, no
            pickles); None: the preset's own (compact for "paper").
        synth_seed: seed of the synthetic dataset.
        val_fraction: share of training scenes used for validation when the
            dataset has no validation split.
        max_train_pairs: use only the first N training pairs (quick runs).
        max_eval_pairs: use only the first N pairs of each val/test group.
        seed: seed of the shuffling.
    """

    def __init__(
        self,
        root: str | None = None,
        task: Literal["f2s", "s2s", "all"] = "f2s",
        batch_size: int = 64,
        num_workers: int = 0,
        persistent_workers: bool = False,
        pin_memory: bool = False,
        k: int = KNN_K,
        max_dist: float | None = KNN_MAX_DIST,
        vl_dim: int = 256,
        text_dim: int = 384,
        cache_dir: str | None = None,
        synth_preset: str = "default",
        synth_layout: Literal["released", "compact"] | None = None,
        synth_seed: int = 0,
        val_fraction: float = 0.1,
        max_train_pairs: int | None = None,
        max_eval_pairs: int | None = None,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if task not in TRAINING_TASKS:
            raise ValueError(f"task must be f2s, s2s or all, got {task!r}")
        self.save_hyperparameters()
        self.root = root
        self.task = task
        self.batch_size = batch_size
        self.num_workers = num_workers
        self.persistent_workers = persistent_workers and num_workers > 0
        self.pin_memory = pin_memory
        self.k, self.max_dist = k, max_dist
        self.vl_dim, self.text_dim = vl_dim, text_dim
        self.cache_dir = Path(cache_dir) if cache_dir else default_cache_dir()
        self.synth_preset, self.synth_seed = synth_preset, synth_seed
        self.synth_layout = synth_layout
        self.val_fraction = val_fraction
        self.max_train_pairs, self.max_eval_pairs = max_train_pairs, max_eval_pairs
        self.seed = seed
        self.datasets: dict[str, list[PairDataset]] = {}

    # -- locations ---------------------------------------------------------
    @property
    def data_root(self) -> Path:
        """The dataset root actually used (the synthetic one when root is None)."""
        if self.root is not None:
            return Path(self.root)
        # a layout other than the preset's own gets its own folder, so switching
        # layouts never regenerates over (and deletes) the other one
        own = PRESET_LAYOUT.get(self.synth_preset, "released")
        layout = self.synth_layout or own
        tag = "" if layout == own else f"-{layout}"
        return self.cache_dir / f"synth-{self.synth_preset}{tag}-seed{self.synth_seed}"

    def _groups(self, split: str) -> list[tuple[str, str]]:
        tasks = {"f2s": ("f2s",), "s2s": ("s2s",), "all": ("f2s", "s2s")}[self.task]
        order = {"self": 0, "cross": 1, "open_vocab": 2, "subscan": 3}
        found = sorted(
            {(s.task, s.group) for s in self._sources[split] if s.task in tasks},
            key=lambda tg: order[tg[1]],
        )
        if split == "training":
            return [("+".join(g for _, g in found), "train")] if found else []
        return found

    # -- Lightning hooks -----------------------------------------------------
    def prepare_data(self) -> None:
        """Generate the synthetic dataset (if needed) and convert pickles to shards.

        The synthetic set in the cache is regenerated when its generator marker
        (version, seed, preset, all parameters) differs from the current one, so
        a set made by an older generator or older defaults is never reused.
        """
        root = self.data_root
        if self.root is None:
            generate(  # returns at once when `root` already holds this dataset
                root,
                seed=self.synth_seed,
                preset=self.synth_preset,
                workers=max(1, min(os.cpu_count() or 1, 8)),
                overwrite=True,
                layout=self.synth_layout,
            )
        self._convert()

    def _convert(self) -> dict[str, list[Path]]:
        root = self.data_root
        if not root.exists():
            raise DataError("dataset root does not exist", path=root)
        tag = hashlib.sha1(str(root.resolve()).encode()).hexdigest()[:8]
        shard_root = self.cache_dir / "shards" / f"{root.name}-{tag}"
        if is_compact(root):
            return self._compact_shards(root, shard_root)
        self._sources = discover(root, self.val_fraction)
        scale = float(read_meta_data(root)["scale"])
        return {
            split: build_cache(srcs, shard_root / split, scale, self.k, self.max_dist)
            for split, srcs in self._sources.items()
            if srcs
        }

    def _compact_shards(self, root: Path, shard_root: Path) -> dict[str, list[Path]]:
        """The shards of a dataset stored as shards; copies with this module's
        kNN edges (in the cache folder) where the stored ones differ."""
        params, by_split = read_compact_index(root)
        self._sources = {
            split: [SourceFile(d, task, group) for d, task, group in rows]
            for split, rows in by_split.items()
        }
        same = params["k"] == self.k and params["max_dist"] == self.max_dist
        out = {}
        for split, srcs in self._sources.items():
            if not srcs:
                continue
            dirs = [s.path for s in srcs]
            if not same:
                tag = f"k{self.k}-d{self.max_dist}"
                dirs = reedge_cache(
                    dirs, shard_root / f"{split}-{tag}", self.k, self.max_dist
                )
            out[split] = dirs
        return out

    def trains_on(self, source: SourceFile) -> bool:
        """Whether a training file is trained on: its task is this DataModule's,
        and open-vocabulary files only with ``task="all"`` (the paper trains F2S
        and S2S on the 509-label set; its all-data experiment adds them)."""
        tasks = {"f2s", "s2s"} if self.task == "all" else {self.task}
        return source.task in tasks and (
            self.task == "all" or source.group != "open_vocab"
        )

    def setup(self, stage: str | None = None) -> None:
        """Open the converted shards (prepare_data must have run, on rank 0)."""
        shard_dirs = self._convert()  # cheap when converted: only checks names
        for split in SPLITS:
            dirs = shard_dirs.get(split, [])
            items = []
            for task, group in self._groups(split):
                if split == "training":
                    keep = [
                        d
                        for d, s in zip(dirs, self._sources[split])
                        if self.trains_on(s)
                    ]
                    name = "train"
                else:
                    keep = [
                        d
                        for d, s in zip(dirs, self._sources[split])
                        if (s.task, s.group) == (task, group)
                    ]
                    name = group
                if not keep:
                    continue
                cache = PairCache(keep)
                self._check_dims(cache)
                items.append(PairDataset(cache, name))
            self.datasets[split] = items
        missing = [sp for sp in ("validation", "test") if not self.datasets[sp]]
        if missing and self.datasets["training"]:
            self._hold_out_pairs(shard_dirs["training"], missing)

    def _hold_out_pairs(self, dirs: list[Path], missing: list[str]) -> None:
        """Split the training pairs by pair when a split has no scene of its own.

        A dataset of a few scans (e.g. ``python -m sga.build`` of two scans of one
        room) has no validation or test scene. Per group, a deterministic
        `val_fraction` of the training pairs (at least one; chosen by a hash of
        the seed, the group and the pair index) becomes each missing split, and
        training keeps the rest. Pairs of one scene are then on both sides of the
        split, which is said in a warning: such a validation measures fitting
        more than generalisation.
        """
        kept = [
            (d, s) for d, s in zip(dirs, self._sources["training"]) if self.trains_on(s)
        ]
        train = self.datasets["training"][0]
        offsets = train.cache.offsets  # one per shard of `kept`, in its order
        in_train = np.ones(offsets[-1], dtype=bool)
        held: dict[str, list[PairDataset]] = {sp: [] for sp in missing}
        order = {"self": 0, "cross": 1, "open_vocab": 2, "subscan": 3}
        notes = []
        for group in sorted({s.group for _, s in kept}, key=lambda g: order.get(g, 9)):
            idx = np.concatenate(
                [
                    np.arange(offsets[k], offsets[k + 1])
                    for k, (_, s) in enumerate(kept)
                    if s.group == group
                ]
            )
            n_out = max(1, round(self.val_fraction * len(idx)))
            if len(idx) < 1 + n_out * len(missing):
                notes.append(f"{group}: {len(idx)} pairs, too few to hold any out")
                continue
            rank = sorted(
                idx.tolist(),
                key=lambda i: hashlib.sha1(
                    f"{self.seed}:{group}:{i}".encode()
                ).digest(),
            )
            for j, sp in enumerate(missing):
                chosen = np.sort(np.array(rank[j * n_out : (j + 1) * n_out]))
                in_train[chosen] = False
                held[sp].append(PairDataset(train.cache, group, chosen))
            notes.append(f"{group}: {n_out} of {len(idx)} pairs per split")
        self.datasets["training"] = [
            PairDataset(train.cache, train.name, np.flatnonzero(in_train))
        ]
        for sp in missing:
            self.datasets[sp] = held[sp]
        rank_zero_warn(
            f"{self.data_root}: no {' or '.join(missing)} scenes; held out training "
            f"pairs by pair instead ({'; '.join(notes)}). Pairs of one scene are on "
            "both sides of this split, so validation measures fitting more than "
            "generalisation."
        )

    def _check_dims(self, cache: PairCache) -> None:
        if len(cache) and (cache.vl_dim, cache.text_dim) != (
            self.vl_dim,
            self.text_dim,
        ):
            raise DataError(
                f"data has vl_dim={cache.vl_dim}, text_dim={cache.text_dim} but the "
                f"data module was configured with vl_dim={self.vl_dim}, "
                f"text_dim={self.text_dim} (set --data.vl_dim/--data.text_dim)",
                path=str(self.data_root),
            )

    # -- loaders -------------------------------------------------------------
    def _loader(self, ds: PairDataset, shuffle: bool, limit: int | None) -> DataLoader:
        if limit is not None and limit < len(ds):
            ds = _Limited(ds, limit)
        # a generator on every loader keeps the global RNG (dropout) untouched by
        # data loading, which makes resumed runs repeat uninterrupted ones
        g = torch.Generator()
        g.manual_seed(self.seed)
        return DataLoader(
            ds,
            batch_size=self.batch_size,
            sampler=EpochShuffle(len(ds), self.seed) if shuffle else None,
            num_workers=self.num_workers,
            persistent_workers=self.persistent_workers,
            pin_memory=self.pin_memory,
            collate_fn=_unwrap,
            generator=g,
            drop_last=False,
        )

    def _need(self, split: str) -> list[PairDataset]:
        if not self.datasets:
            self.setup()
        items = self.datasets.get(split, [])
        if not items:
            raise DataError(
                f"no {split} pairs for task {self.task}", path=str(self.data_root)
            )
        return items

    def train_dataloader(self) -> DataLoader:
        return self._loader(self._need("training")[0], True, self.max_train_pairs)

    def val_dataloader(self) -> list[DataLoader]:
        return [
            self._loader(d, False, self.max_eval_pairs)
            for d in self._need("validation")
        ]

    def test_dataloader(self) -> list[DataLoader]:
        return [self._loader(d, False, self.max_eval_pairs) for d in self._need("test")]

    def predict_dataloader(self) -> list[DataLoader]:
        return self.test_dataloader()

    def group_names(self, split: str) -> list[str]:
        """Names of the loaders of a split, in order (e.g. ["self", "cross"])."""
        return [d.name for d in self._need(split)]


class _Limited(PairDataset):
    """The first `limit` pairs of a dataset."""

    def __init__(self, ds: PairDataset, limit: int) -> None:
        super().__init__(ds.cache, ds.name, ds.indices)
        self.limit = limit

    def __len__(self) -> int:
        return self.limit
