from .dispatch import ALLOCATORS, allocate, allocator_params
from .flow import COST_SCALE, mcf, mcf_single, tiebreak_priority
from .flow_reference import mcf_networkx
from .nearest import mnn

__all__ = [
    "ALLOCATORS",
    "COST_SCALE",
    "allocate",
    "allocator_params",
    "mcf",
    "mcf_networkx",
    "mcf_single",
    "mnn",
    "tiebreak_priority",
]
