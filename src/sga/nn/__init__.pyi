from .attention import CrossBlock, Linear, SelfBlock, key_mask
from .dgsa import (
    DGSAConv,
    DistanceGate,
    NeighbourTable,
    neighbour_pairs,
    neighbour_table,
)
from .positional import (
    LearnableFourierPositionalEncoding,
    SinusoidalEncoding,
    apply_rotary,
    sinusoidal_encoding,
)

__all__ = [
    "CrossBlock",
    "DGSAConv",
    "DistanceGate",
    "LearnableFourierPositionalEncoding",
    "Linear",
    "NeighbourTable",
    "SelfBlock",
    "SinusoidalEncoding",
    "apply_rotary",
    "key_mask",
    "neighbour_pairs",
    "neighbour_table",
    "sinusoidal_encoding",
]
