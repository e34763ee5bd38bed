"""Layers: distance-gated spatial attention, LightGlue attention blocks, encodings.

The names are loaded on first use (:mod:`lazy_loader`; the imports are in
``__init__.pyi``), so importing one module of the package loads only what
that module needs.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
