"""Positional encodings. E: edges/items, B: batch, N: nodes, H: heads, Dh: head dim."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


def sinusoidal_encoding(
    x: Tensor, dim: int, scale: float = 10.0, max_period: float = 1000.0
) -> Tensor:
    """Vaswani sinusoidal encoding of scalars `[*]` -> `[*, dim]` (sin half, cos half).

    Args:
        x: scalars, e.g. distances in metres.
        dim: output width (even).
        scale: multiplies `x` before encoding (10 = decimetres for metric input).
        max_period: longest period, in units of `x * scale`.
    """
    if dim % 2:
        raise ValueError(f"dim must be even, got {dim}")
    half = dim // 2
    freqs = torch.exp(
        -math.log(max_period)
        * torch.arange(half, device=x.device, dtype=x.dtype)
        / half
    )
    arg = (x * scale).unsqueeze(-1) * freqs  # [*, half]
    return torch.cat([arg.sin(), arg.cos()], dim=-1)


class SinusoidalEncoding(nn.Module):
    """Fixed sinusoidal encoding of scalar inputs (see :func:`sinusoidal_encoding`).

    Args:
        dim: output width (even).
        scale: multiplies the input before encoding.
        max_period: longest period, in units of the scaled input.
    """

    def __init__(self, dim: int = 32, scale: float = 10.0, max_period: float = 1000.0):
        super().__init__()
        if dim % 2:
            raise ValueError(f"dim must be even, got {dim}")
        self.dim, self.scale, self.max_period = dim, scale, max_period

    def forward(self, x: Tensor) -> Tensor:
        """`[*]` -> `[*, dim]`."""
        return sinusoidal_encoding(x, self.dim, self.scale, self.max_period)

    def extra_repr(self) -> str:
        return f"dim={self.dim}, scale={self.scale}, max_period={self.max_period}"


class LearnableFourierPositionalEncoding(nn.Module):
    """LightGlue's learnable Fourier features, used as a rotary encoding.

    `emb = [cos(W x), sin(W x)]` with each frequency repeated twice so that it
    rotates one (even, odd) pair of channels (:func:`apply_rotary`).

    Args:
        in_dim: coordinate dimension (3 for 3D positions).
        dim: encoded width (the attention head dim; even).
        gamma: initial frequency spread, W ~ N(0, gamma^-2).
    """

    def __init__(self, in_dim: int = 3, dim: int = 64, gamma: float = 1.0):
        super().__init__()
        if dim % 2:
            raise ValueError(f"dim must be even, got {dim}")
        self.gamma = gamma
        self.Wr = nn.Linear(in_dim, dim // 2, bias=False)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        nn.init.normal_(self.Wr.weight, mean=0.0, std=self.gamma**-2)

    def forward(self, x: Tensor) -> Tensor:
        """Positions `[B, N, in_dim]` -> rotary table `[2, B, 1, N, dim]` (cos, sin)."""
        proj = self.Wr(x)  # [B, N, dim/2]
        emb = torch.stack([proj.cos(), proj.sin()], dim=0).unsqueeze(-3)
        return emb.repeat_interleave(2, dim=-1)


def rotate_half(x: Tensor) -> Tensor:
    """Rotate channel pairs by 90 degrees: (a, b) -> (-b, a)."""
    x = x.unflatten(-1, (-1, 2))
    x1, x2 = x.unbind(dim=-1)
    return torch.stack((-x2, x1), dim=-1).flatten(start_dim=-2)


def apply_rotary(freqs: Tensor, t: Tensor) -> Tensor:
    """Apply a rotary table `[2, B, 1, N, Dh]` to `t` `[*, B, H, N, Dh]` (or a
    packed table `[2, T, 1, Dh]` to `t` `[*, T, H, Dh]`)."""
    return t * freqs[0] + rotate_half(t) * freqs[1]
