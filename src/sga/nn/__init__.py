"""Layers: distance-gated spatial attention, LightGlue attention blocks, encodings."""

from sga.nn.attention import CrossBlock, SelfBlock, key_mask
from sga.nn.dgsa import DGSAConv, DistanceGate, neighbour_pairs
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
    "SelfBlock",
    "SinusoidalEncoding",
    "apply_rotary",
    "key_mask",
    "neighbour_pairs",
    "sinusoidal_encoding",
]
