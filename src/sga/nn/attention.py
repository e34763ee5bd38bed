"""LightGlue attention blocks with padding masks. B: batch, M/N: nodes of graph 0/1,
D: width, H: heads, Dh: head dim."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.autograd.function import once_differentiable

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


_REDUCED = (torch.bfloat16, torch.float16)


def _cacheable(*params: Tensor) -> bool:
    """Whether derived weights of `params` may be cached: not for tensors made
    under `torch.inference_mode`, which keep no version counter (an in-place
    update could not be seen)."""
    return not any(t.is_inference() for t in params)


def _autocast(t: Tensor) -> bool:
    """Whether autocast is on for `t`'s device (mixed-precision training and
    validation: its casts apply to functional ops only, not to the fused path's
    in-place products)."""
    try:
        return torch.is_autocast_enabled(t.device.type)
    except TypeError:  # torch < 2.4: no device argument
        if t.device.type == "cpu":
            return torch.is_autocast_cpu_enabled()
        return torch.is_autocast_enabled()


def _version(t: Tensor) -> int:
    """In-place version counter; -1 for inference tensors (they keep none: only
    derived weights made under inference mode, never modified, get here)."""
    return -1 if t.is_inference() else t._version


def _snapshot(*params: Tensor) -> tuple:
    """What identifies the values of `params` for a cache: a detached view of each
    (it pins the storage, so no later tensor can reuse its address) and its
    version."""
    return tuple((t.detach(), _version(t)) for t in params)


def _unchanged(snapshot: tuple | None, *params: Tensor) -> bool:
    """Whether `params` still hold the values recorded by :func:`_snapshot`: same
    storage, dtype and shape, and no in-place update since (updates through
    ``.data`` bypass the version counter and are not seen)."""
    return snapshot is not None and all(
        v.data_ptr() == t.data_ptr()
        and v.dtype == t.dtype
        and v.shape == t.shape
        and ver == _version(t)
        for (v, ver), t in zip(snapshot, params, strict=True)
    )


def _bucket(m: int) -> int:
    """`m` rows rounded up (to 16 up to 256, then to 128): oneDNN compiles a
    kernel per shape and keeps it, so a stream of graphs of every size must
    reach it in few shapes (bounded memory; padding costs at most 127 rows).
    No rows become one step of zero rows (oneDNN has no empty product)."""
    step = 16 if m <= 256 else 128
    return max(-(-m // step), 1) * step  # at least one step: no empty product


def _pad_rows(x: Tensor, rows: int) -> Tensor:
    """`x` `[M, K]` with zero rows appended up to `rows`, contiguous."""
    x = x.contiguous()
    if rows == x.shape[0]:
        return x
    return torch.cat([x, x.new_zeros(rows - x.shape[0], x.shape[1])])


def _onednn(x: Tensor, w: Tensor, b: Tensor | None = None) -> Tensor:
    """``x @ w.T + b`` of `x` `[M, K]` and `w` `[N, K]` (contiguous, or
    oneDNN's packed copy) on oneDNN, the rows padded to :func:`_bucket`."""
    m = x.shape[0]
    rows = _bucket(m)
    y = torch.ops.mkldnn._linear_pointwise(_pad_rows(x, rows), w, b, "none", [], "")
    return y if rows == m else y[:m]


@functools.cache
def _onednn_linear() -> bool:
    """Whether oneDNN's prepacked fp32 linear (the kernels of PyTorch's own CPU
    inference compiler, ``torch.ops.mkldnn``) runs here: tried once."""
    try:
        w = torch.ones(2, 3)
        packed = torch.ops.mkldnn._reorder_linear_weight(w, 1)
        y = torch.ops.mkldnn._linear_pointwise(
            torch.ones(1, 3), packed, None, "none", [], ""
        )
        return bool(torch.equal(y, torch.full((1, 2), 3.0)))
    except (AttributeError, RuntimeError, NotImplementedError):
        return False


def _onednn_here(x: Tensor) -> bool:
    """Whether oneDNN may take a product of `x`: fp32 on CPU, no autocast, not
    inside ``torch.compile`` (inductor cannot lower these kernels), oneDNN on
    (``torch.backends.mkldnn.enabled``) and working (:func:`_onednn_linear`)."""
    return (
        x.device.type == "cpu"
        and x.dtype == torch.float32
        and not _autocast(x)
        and not torch.compiler.is_compiling()
        and torch.backends.mkldnn.enabled
        and _onednn_linear()
    )


def _prepacked(x: Tensor, *params: Tensor) -> bool:
    """Whether a product of `x` with fp32 weights `params` runs on oneDNN's
    prepacked kernels: CPU inference (no autograd, no autocast) with weights
    whose values a cache can follow (:func:`_cacheable`)."""
    return (
        params[0].dtype == torch.float32
        and not torch.is_grad_enabled()
        and _cacheable(*params)
        and _onednn_here(x)
    )


def _cached_packed(
    owner: nn.Module, outin: Callable[[], Tensor], *params: Tensor
) -> Tensor:
    """oneDNN's packed copy of the `[out, in]` weight that `outin` gives from
    `params`, cached on `owner` until a parameter changes."""
    cache = owner._packed_cache
    if cache is None or not _unchanged(cache[0], *params):
        w = outin().contiguous()
        cache = (
            _snapshot(*params),
            torch.ops.mkldnn._reorder_linear_weight(w, PACK_ROWS),
        )
        owner._packed_cache = cache
    return cache[1]


def _packed_linear(x: Tensor, packed: Tensor, bias: Tensor | None) -> Tensor:
    """``x @ W.T + b`` `[T, in]` -> `[T, out]` with oneDNN's packed weight."""
    return _onednn(x, packed, bias)


class _OneDNNLinear(torch.autograd.Function):
    """``F.linear(x, w, b)`` (`w` `[out, in]`) with both passes' products on
    oneDNN: fp32 training on CPU, where MKL's products are the slower (2.5-3x
    on an AMD EPYC, ``bench/bench_training.py``). The same values to fp32
    rounding."""

    @staticmethod
    def forward(ctx, x: Tensor, w: Tensor, b: Tensor | None) -> Tensor:  # noqa: D102
        ctx.save_for_backward(x, w)
        ctx.has_bias = b is not None
        y = _onednn(x, w.contiguous(), b)
        return y if y._base is None else y.clone()  # not a view: in-place ops work

    @staticmethod
    @once_differentiable  # oneDNN's products have no derivative of their own
    def backward(ctx, gy: Tensor) -> tuple[Tensor | None, ...]:  # noqa: D102
        x, w = ctx.saved_tensors
        gy = gy.contiguous()
        gx = gw = None
        if ctx.needs_input_grad[0]:  # gy @ w
            gx = _onednn(gy, w.t().contiguous())
        if ctx.needs_input_grad[1]:  # gy.T @ x, summed over rows padded too
            rows = _bucket(len(x))
            gyp, xp = _pad_rows(gy, rows), _pad_rows(x, rows)
            gw = _onednn(gyp.t().contiguous(), xp.t().contiguous())
        gb = gy.sum(0) if ctx.has_bias and ctx.needs_input_grad[2] else None
        return gx, gw, gb


def linear(x: Tensor, weight: Tensor, bias: Tensor | None = None) -> Tensor:
    """``F.linear`` (`weight` `[out, in]`, any layout), its products on oneDNN
    for fp32 on CPU without autocast (:class:`_OneDNNLinear` with autograd,
    one oneDNN product without)."""
    if not _onednn_training(x, weight, grad=None):
        return F.linear(x, weight, bias)
    x2 = x.reshape(-1, x.shape[-1]).contiguous()
    if torch.is_grad_enabled():
        y = _OneDNNLinear.apply(x2, weight, bias)
    else:
        y = _onednn(x2, weight.contiguous(), bias)
    return y.view(*x.shape[:-1], weight.shape[0])


def _onednn_training(x: Tensor, w: Tensor, grad: bool | None = True) -> bool:
    """Whether a product of `x` with the fp32 weight `w` runs on oneDNN: CPU,
    no autocast, and autograd on (`grad` True; None: either)."""
    return (
        w.dtype == torch.float32
        and (grad is None or torch.is_grad_enabled() == grad)
        and _onednn_here(x)
    )


#: the rows the packed weights are laid out for (a relocaliser's frame and map,
#: a batch-1 pair); any other number of rows works as well
PACK_ROWS = 32


_CACHES = ("_packed_cache", "_outin_cache", "_fuse_cache")


def _state_without_caches(module: nn.Module) -> dict:
    """A module's ``__dict__`` without the weights derived from its parameters
    (made again when needed; oneDNN's packed copies cannot be copied or
    pickled)."""
    state = dict(module.__dict__)
    for key in _CACHES:
        state.pop(key, None)
    return state


def _cached_outin(owner: nn.Module, weight: Tensor) -> Tensor:
    """A contiguous `[out, in]` copy of an `[in, out]` weight, cached on `owner`
    until the weight changes."""
    cache = owner._outin_cache
    if cache is None or not _unchanged(cache[0], weight):
        cache = (_snapshot(weight), weight.t().contiguous())
        owner._outin_cache = cache
    return cache[1]


class Linear(nn.Module):
    """`nn.Linear` with its weight stored transposed, `[in, out]`.

    Same maths and initialisation as `nn.Linear`; ``x @ W + b`` with a contiguous
    `[in, out]` weight is up to 2x faster on CPU for the few-row inputs of
    batch-1 matching (MKL packs a transposed weight on every call). bf16/fp16
    inference is the other way round (oneDNN's few-row kernels want `[out, in]`):
    there a transposed copy is cached until the weight changes. fp32 inference
    on CPU runs on oneDNN's prepacked weight, also cached until the weight
    changes: 2.3x faster than MKL's products from 5 rows to 1,728 on an AMD
    EPYC (``bench/bench_models.py``), the same values to fp32 rounding; fp32
    training on CPU runs both passes' products on oneDNN
    (:class:`_OneDNNLinear`). The caches follow the version counter; an
    update it does not see (``.data``, a fused optimizer's step) is seen after
    a forward with autograd on, which drops them. They are not copied or
    pickled.

    Args:
        in_features: input width.
        out_features: output width.
        bias: add a bias.
    """

    def __init__(self, in_features: int, out_features: int, bias: bool = True):
        super().__init__()
        self.in_features, self.out_features = in_features, out_features
        self.weight = nn.Parameter(torch.empty(in_features, out_features))
        self.bias = nn.Parameter(torch.empty(out_features)) if bias else None
        self.reset_parameters()

    def reset_parameters(self) -> None:
        bound = 1.0 / math.sqrt(self.in_features) if self.in_features else 0.0
        nn.init.uniform_(self.weight, -bound, bound)  # = nn.Linear's kaiming(a=5**.5)
        if self.bias is not None:
            nn.init.uniform_(self.bias, -bound, bound)

    _outin_cache: tuple | None = None
    _packed_cache: tuple | None = None

    def __getstate__(self) -> dict:
        return _state_without_caches(self)

    def forward(self, x: Tensor) -> Tensor:
        """`[*, in]` -> `[*, out]`."""
        w = self.weight
        if w.dtype in _REDUCED and not torch.is_grad_enabled() and _cacheable(w):
            # bf16/fp16 inference: oneDNN's few-row kernels prefer `[out, in]`
            return F.linear(x, _cached_outin(self, self.weight), self.bias)
        x2 = x.reshape(-1, self.in_features)
        if _prepacked(x, w):  # fp32 inference: oneDNN's prepacked weight
            packed = _cached_packed(self, w.t, w)
            return _packed_linear(x2, packed, self.bias).view(
                *x.shape[:-1], self.out_features
            )
        if torch.is_grad_enabled():  # a step may follow that no cache can see
            self._packed_cache = self._outin_cache = None  # (a fused optimizer's)
        if _onednn_training(x, w):  # fp32 training on CPU: oneDNN's products
            y = _OneDNNLinear.apply(x2.contiguous(), w.t(), self.bias)
            return y.view(*x.shape[:-1], self.out_features)
        if self.bias is None:
            y = x2 @ self.weight
        else:
            y = torch.addmm(self.bias, x2, self.weight)
        return y.view(*x.shape[:-1], self.out_features)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, out_features={self.out_features}"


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
        return _state_without_caches(self)

    def _update(self, x: Tensor, ctx: Tensor, out: Linear) -> Tensor:
        """`x`, `ctx` `[T, D]` -> updated `x` `[T, D]`."""
        first = self.ffn[0]
        params = (first.weight, first.bias, out.weight, out.bias)
        if torch.is_grad_enabled():  # a step may follow that no cache can see
            self._fuse_cache = self._outin_cache = self._packed_cache = None
        if torch.is_grad_enabled() or _autocast(x) or not _cacheable(*params):
            return x + self.ffn(torch.cat([x, out(ctx)], -1))
        if self._fuse_cache is None or not _unchanged(self._fuse_cache[0], *params):
            d = out.weight.shape[0]
            w1x, w1m = first.weight[:d], first.weight[d:]
            w = torch.cat([w1x, out.weight @ w1m])  # [2D, 2D]
            b = first.bias + out.bias @ w1m
            self._fuse_cache = (_snapshot(*params), w, b)
        _, w, b = self._fuse_cache
        if w.dtype in _REDUCED:
            h = F.linear(torch.cat([x, ctx], -1), _cached_outin(self, w), b)
        elif _prepacked(x, *params):  # the folded weight follows the parameters
            packed = _cached_packed(self, w.t, w)
            h = _packed_linear(torch.cat([x, ctx], -1), packed, b)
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
