"""Metrics: the paper's node-matching accuracy, precision, recall and F1.

The names are loaded on first use (:mod:`lazy_loader`, from ``__init__.pyi``):
``import sga.metrics.registration`` does not load torchmetrics.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
