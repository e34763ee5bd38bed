"""Layers: distance-gated spatial attention, LightGlue attention blocks, encodings."""

from sga.nn.attention import CrossBlock, Linear, SelfBlock, key_mask
from sga.nn.dgsa import (
    DGSAConv,
    DistanceGate,
    NeighbourTable,
    neighbour_pairs,
    neighbour_table,
)
from sga.nn.positional import (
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
