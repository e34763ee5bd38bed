"""Native pair cache: released pickles converted once into memory-mapped shards.

P: pairs, G: unique graphs, T: nodes of all unique graphs, E: edges, B: batch.

One shard per source pickle (`<cache>/<shard>/`): the unique graphs of that file
(a scan graph shared by thousands of frame pairs is stored once), their kNN edges,
and the pairs as graph ids + ground truth. Text features are stored once per
distinct vector (`text_table`, in practice one row per label) and indexed per
node (`text_index`). Each shard is written by the crash-safe folder replace of
:mod:`sga.data.durable` (completion marker last), and a converter holds the
cache folder's writer lock: an interrupted conversion resumes where it stopped,
a concurrent one waits and then reuses, and a half-written shard is never used.
Loading a batch is numpy fancy indexing on memory-mapped arrays, with no
per-pair Python objects. The synthetic generator writes shards directly
(:func:`write_shard`, its ``layout="compact"``), without pickles.

The package: :mod:`~.arrays` (arrays, version, open-file budget),
:mod:`~.write` (pickles and pairs into shards), :mod:`~.shard` (one shard,
opened and checked), :mod:`~.batches` (:class:`PairCache` and its collate),
:mod:`~.folders` (a cache folder built under its lock), :mod:`~.compact` (the
compact dataset layout's ``shards/index.json``).

The names are loaded on first use (:mod:`lazy_loader`; the imports are in
``__init__.pyi``), so importing one module of the package loads only what
that module needs.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
