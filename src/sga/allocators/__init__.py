"""Allocators: score matrices to matches (no parameters, no grad).

- :func:`mnn`: mutual nearest neighbours above a threshold (one-to-one).
- :func:`mcf`: the paper's iterative min-cost flow (many-to-one), batched and exact;
  :func:`mcf_single` for one problem, :func:`mcf_networkx` the networkx reference.
"""

from sga.allocators.dispatch import ALLOCATORS, allocate, allocator_params
from sga.allocators.flow import COST_SCALE, mcf, mcf_single, tiebreak_priority
from sga.allocators.flow_reference import mcf_networkx
from sga.allocators.nearest import mnn

__all__ = [
    "allocator_params",
    "ALLOCATORS",
    "allocate",
    "COST_SCALE",
    "mcf",
    "mcf_networkx",
    "mcf_single",
    "mnn",
    "tiebreak_priority",
]
