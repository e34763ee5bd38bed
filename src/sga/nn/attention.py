"""LightGlue attention blocks with padding masks. B: batch, M/N: nodes of graph 0/1,
D: width, H: heads, Dh: head dim."""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sga.nn.linear import (
    REDUCED,
    Linear,
    autocast_on,
    cacheable,
    cached_outin,
    cached_packed,
    onednn_product,
    prepacked,
    snapshot,
    state_without_caches,
    unchanged,
)
from sga.nn.positional import apply_rotary


def key_mask(mask: Tensor | None) -> tuple[Tensor | None, Tensor | None]:
    """SDPA mask `[B, 1, 1, N]` from a key mask `[B, N]`, and `[B]` "has a key".

    A sample without any valid key may attend to everything (keeps softmax
    finite); its messages must then be zeroed with the returned `[B]` flag.
    Returns `(None, None)` when there is no mask.
    """
    if mask is None:
        return None, None
    has = mask.any(-1)  # [B]
    allowed = mask | ~has.unsqueeze(-1)
    return allowed[:, None, None, :], has


def _ffn(dim: int) -> nn.Sequential:
    """LightGlue's update MLP on `[x || message]`."""
    return nn.Sequential(
        Linear(2 * dim, 2 * dim),
        nn.LayerNorm(2 * dim, elementwise_affine=True),
        nn.GELU(),
        Linear(2 * dim, dim),
    )


class _FusedUpdate:
    """Mixin: the update `x + FFN([x || W_o ctx + b_o])` of a LightGlue block.

    Without autograd (inference) the output projection is folded into the first
    FFN layer, `[x || ctx] @ [W1x ; W_o W1m] + (b1 + b_o W1m)`: the same function
    with about 10% fewer FLOPs and weight bytes per layer. The folded weights are
    cached and recomputed whenever a parameter changes (version counter, storage,
    dtype). Parameters created under `torch.inference_mode` keep no version
    counter: for them nothing is cached and the unfused update runs. Updates
    through ``param.data`` and fused optimizers' steps bypass the version
    counter: a forward with autograd on (a training step) drops the caches.
    """

    ffn: nn.Sequential
    _fuse_cache: tuple | None = None
    _outin_cache: tuple | None = None
    _packed_cache: tuple | None = None

    def __getstate__(self) -> dict:
        return state_without_caches(self)

    def _update(self, x: Tensor, ctx: Tensor, out: Linear) -> Tensor:
        """`x`, `ctx` `[T, D]` -> updated `x` `[T, D]`."""
        first = self.ffn[0]
        params = (first.weight, first.bias, out.weight, out.bias)
        if torch.is_grad_enabled():  # a step may follow that no cache can see
            self._fuse_cache = self._outin_cache = self._packed_cache = None
        if torch.is_grad_enabled() or autocast_on(x) or not cacheable(*params):
            return x + self.ffn(torch.cat([x, out(ctx)], -1))
        if self._fuse_cache is None or not unchanged(self._fuse_cache[0], *params):
            d = out.weight.shape[0]
            w1x, w1m = first.weight[:d], first.weight[d:]
            w = torch.cat([w1x, out.weight @ w1m])  # [2D, 2D]
            b = first.bias + out.bias @ w1m
            self._fuse_cache = (snapshot(*params), w, b)
        _, w, b = self._fuse_cache
        if w.dtype in REDUCED:
            h = F.linear(torch.cat([x, ctx], -1), cached_outin(self, w), b)
        elif prepacked(x, *params):  # the folded weight follows the parameters
            packed = cached_packed(self, w.t, w)
            h = onednn_product(torch.cat([x, ctx], -1), packed, b)
        else:
            d = x.shape[-1]
            h = torch.addmm(b, x, w[:d]).addmm_(ctx, w[d:])  # = [x || ctx] @ w + b
        return x + self.ffn[1:](h)


class Tokens(NamedTuple):
    """Where the real tokens of two padded graphs `[B, M, *]`, `[B, N, *]` sit in
    one packed matrix `[T0 + T1, *]` (graph 0's first).

    Position-wise layers (projections, FFN) run on the packed real tokens only,
    attention on the padded layout: on a padded batch of frame/scan pairs most
    rows are padding (e.g. 820 real of 2080 padded tokens at batch 32), and the
    padding's result is never read. `index0`/`index1` are the flat positions
    `[T0]`, `[T1]` of the real tokens in `[B*M]`, `[B*N]`; None when every token
    is real (then packing is a reshape).
    """

    b: int
    m: int
    n: int
    index0: Tensor | None
    index1: Tensor | None

    @classmethod
    def of(cls, mask0: Tensor, mask1: Tensor) -> Tokens:
        """The layout of masks `[B, M]`, `[B, N]` (True = real token)."""
        (b, m), n = mask0.shape, mask1.shape[1]
        if bool(mask0.all() & mask1.all()):
            return cls(b, m, n, None, None)
        idx0 = mask0.reshape(-1).nonzero().squeeze(1)
        idx1 = mask1.reshape(-1).nonzero().squeeze(1)
        return cls(b, m, n, idx0, idx1)

    @property
    def full(self) -> bool:
        """Whether every token is real (no padding)."""
        return self.index0 is None

    @property
    def count0(self) -> int:
        """Real tokens of graph 0 (T0)."""
        return self.b * self.m if self.index0 is None else int(self.index0.numel())

    def indices(self, device: torch.device | None = None) -> tuple[Tensor, Tensor]:
        """Flat positions `[T0]`, `[T1]` of the real tokens (also when full)."""
        if self.index0 is not None:
            return self.index0, self.index1
        return (
            torch.arange(self.b * self.m, device=device),
            torch.arange(self.b * self.n, device=device),
        )

    def subset(self, keep: Tensor) -> Tokens:
        """The layout of the packed rows where `keep` `[T0 + T1]` (bool) is True,
        in their packed order (``x[keep]`` is packed in the returned layout)."""
        idx0, idx1 = self.indices(keep.device)
        t = idx0.numel()
        return Tokens(self.b, self.m, self.n, idx0[keep[:t]], idx1[keep[t:]])

    def masks(self, device: torch.device | None = None) -> tuple[Tensor, Tensor]:
        """Real-token masks `[B, M]`, `[B, N]` of this layout."""
        idx0, idx1 = self.indices(device)
        dev = idx0.device
        m0 = torch.zeros(self.b * self.m, dtype=torch.bool, device=dev)
        m1 = torch.zeros(self.b * self.n, dtype=torch.bool, device=dev)
        m0[idx0], m1[idx1] = True, True
        return m0.view(self.b, self.m), m1.view(self.b, self.n)

    def pack(self, x0: Tensor, x1: Tensor) -> Tensor:
        """`[B, M, D]`, `[B, N, D]` -> packed real tokens `[T0 + T1, D]`."""
        f0, f1 = x0.reshape(-1, x0.shape[-1]), x1.reshape(-1, x1.shape[-1])
        if self.index0 is not None:
            f0, f1 = f0.index_select(0, self.index0), f1.index_select(0, self.index1)
        return torch.cat([f0, f1])

    def split(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Packed `[T0 + T1, D]` -> `(t0 [T0, D], t1 [T1, D])`."""
        t = self.count0
        return x[:t], x[t:]

    def pad(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Packed `[T0 + T1, *]` -> padded `[B, M, *]`, `[B, N, *]` (padding 0)."""
        t0, t1 = self.split(x)
        rest = x.shape[1:]
        if self.index0 is None:
            return t0.view(self.b, self.m, *rest), t1.view(self.b, self.n, *rest)
        p0 = x.new_zeros(self.b * self.m, *rest).index_copy(0, self.index0, t0)
        p1 = x.new_zeros(self.b * self.n, *rest).index_copy(0, self.index1, t1)
        return p0.view(self.b, self.m, *rest), p1.view(self.b, self.n, *rest)


def dense_rotary(enc0: Tensor, enc1: Tensor) -> Tensor:
    """Rotary tables `[2, B, 1, M, Dh]`, `[2, B, 1, N, Dh]` of two unpadded token
    sets -> the packed table `[2, B*M + B*N, 1, Dh]` of :meth:`SelfBlock.packed`."""
    return torch.cat(
        [e.transpose(2, 3).reshape(2, -1, 1, e.shape[-1]) for e in (enc0, enc1)], 1
    )


class SelfBlock(_FusedUpdate, nn.Module):
    """Self-attention with rotary positions + MLP update (weights shared by 0/1).

    Position-wise layers run on the tokens of both graphs at once; only the
    attention itself is computed per graph.

    Args:
        dim: width D.
        heads: attention heads.
    """

    def __init__(self, dim: int, heads: int):
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim={dim} not divisible by heads={heads}")
        self.heads = heads
        self.Wqkv = Linear(dim, 3 * dim)
        self.out_proj = Linear(dim, dim)
        self.ffn = _ffn(dim)

    def forward(
        self,
        x0: Tensor,
        x1: Tensor,
        enc0: Tensor,
        enc1: Tensor,
        mask0: Tensor | None = None,
        mask1: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Update `x0 [B, M, D]`, `x1 [B, N, D]` (rotary tables `[2, B, 1, *, Dh]`,
        SDPA masks from :func:`key_mask`; every token is updated)."""
        tokens = Tokens(x0.shape[0], x0.shape[1], x1.shape[1], None, None)
        enc = dense_rotary(enc0, enc1)
        return tokens.pad(self.packed(tokens.pack(x0, x1), tokens, enc, mask0, mask1))

    def packed(
        self,
        x: Tensor,
        tokens: Tokens,
        enc: Tensor,
        mask0: Tensor | None = None,
        mask1: Tensor | None = None,
    ) -> Tensor:
        """Update packed real tokens `x [T0 + T1, D]` (layout `tokens`, rotary
        table `enc [2, T0 + T1, 1, Dh]`); as :meth:`forward` on the real tokens."""
        t, h = x.shape[0], self.heads
        qkv = self.Wqkv(x).view(t, 3, h, -1)  # [T, 3, H, Dh]
        qk = apply_rotary(enc, qkv[:, :2].transpose(0, 1))  # q and k: [2, T, H, Dh]
        qkv = torch.cat([qk.transpose(0, 1), qkv[:, 2:]], 1)  # [T, 3, H, Dh]
        ctx = [
            F.scaled_dot_product_attention(
                *qkv_.permute(2, 0, 3, 1, 4),
                attn_mask=mask,  # [3, B, H, *, Dh]
            )
            .transpose(1, 2)
            .flatten(start_dim=-2)
            for qkv_, mask in zip(tokens.pad(qkv), (mask0, mask1), strict=True)
        ]
        return self._update(x, tokens.pack(*ctx), self.out_proj)


class CrossBlock(_FusedUpdate, nn.Module):
    """LightGlue's bidirectional cross-attention (shared query/key) + MLP update.

    Args:
        dim: width D.
        heads: attention heads.
    """

    def __init__(self, dim: int, heads: int):
        super().__init__()
        if dim % heads:
            raise ValueError(f"dim={dim} not divisible by heads={heads}")
        self.heads = heads
        self.to_qkv = Linear(dim, 2 * dim)  # LightGlue's to_qk and to_v, stacked
        self.to_out = Linear(dim, dim)
        self.ffn = _ffn(dim)

    def forward(
        self,
        x0: Tensor,
        x1: Tensor,
        mask0: Tensor | None = None,
        mask1: Tensor | None = None,
        has0: Tensor | None = None,
        has1: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Update `x0 [B, M, D]`, `x1 [B, N, D]`; masks/flags from :func:`key_mask`."""
        tokens = Tokens(x0.shape[0], x0.shape[1], x1.shape[1], None, None)
        x = self.packed(tokens.pack(x0, x1), tokens, mask0, mask1, has0, has1)
        return tokens.pad(x)

    def packed(
        self,
        x: Tensor,
        tokens: Tokens,
        mask0: Tensor | None = None,
        mask1: Tensor | None = None,
        has0: Tensor | None = None,
        has1: Tensor | None = None,
    ) -> Tensor:
        """Update packed real tokens `x [T0 + T1, D]` (layout `tokens`); as
        :meth:`forward` on the real tokens."""
        qkv0, qkv1 = tokens.pad(self.to_qkv(x))

        def heads(t: Tensor) -> tuple[Tensor, Tensor]:
            bb, nn_ = t.shape[:2]
            dh = t.shape[-1] // (2 * self.heads)
            t = t.view(bb, nn_, 2, self.heads, dh).permute(2, 0, 3, 1, 4)
            return t[0], t[1]  # qk, v: [B, H, *, Dh]

        (qk0, v0), (qk1, v1) = heads(qkv0), heads(qkv1)
        m0 = F.scaled_dot_product_attention(qk0, qk1, v1, attn_mask=mask1)
        m1 = F.scaled_dot_product_attention(qk1, qk0, v0, attn_mask=mask0)
        m0 = m0.transpose(1, 2).flatten(start_dim=-2)  # [B, M, D]
        m1 = m1.transpose(1, 2).flatten(start_dim=-2)
        y = self._update(x, tokens.pack(m0, m1), self.to_out)
        # a pair whose other graph is empty gets no cross update at all, as when
        # that pair is matched alone (LightGlue3D then runs self-attention only)
        if has0 is None and has1 is None:
            return y
        keep0, keep1 = (
            torch.ones(tokens.b, dtype=torch.bool, device=x.device) if h is None else h
            for h in (has1, has0)
        )
        keep = tokens.pack(
            keep0.view(-1, 1, 1).expand(-1, tokens.m, 1),
            keep1.view(-1, 1, 1).expand(-1, tokens.n, 1),
        )  # [T0 + T1, 1]
        return torch.where(keep, y, x)
