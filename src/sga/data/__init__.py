"""Scene graph data: model, file formats, synthetic ScanNet-SG, pairs and batches.

The public names are loaded on first use (:mod:`lazy_loader`; the imports are in
``__init__.pyi``): ``import sga.data`` (and so ``import sga.models``) loads
neither torch, Lightning nor PyG until a name that needs them (``SceneGraph``,
``ScanNetSGDataModule``, ``GraphPair``) is used, and ``sga.data.errors`` stays
free of them.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
