"""Allocators: score matrices to matches (no parameters, no grad).

- :func:`mnn`: mutual nearest neighbours above a threshold (one-to-one).
- :func:`mcf`: the paper's iterative min-cost flow (many-to-one), batched and exact;
  :func:`mcf_single` for one problem, :func:`mcf_networkx` the networkx reference.

The names are loaded on first use (:mod:`lazy_loader`; the imports are in
``__init__.pyi``), so importing one module of the package loads only what
that module needs.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
