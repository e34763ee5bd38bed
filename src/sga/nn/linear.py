"""sga's linear layer and its products: cached derived weights, and fp32 on
oneDNN on CPU. T: rows, K: input width, N: output width.

On this project's CPUs MKL's fp32 products are the slower (on an AMD EPYC 105
against oneDNN's 249 GFLOP/s on one core, ``bench/bench_models.py``), so fp32
products on CPU run on oneDNN (:func:`onednn_product`): at inference on a
prepacked weight cached until the weight changes (:func:`cached_packed`), in
training in both passes (:class:`_OneDNNLinear`); elsewhere (GPU, autocast,
float64, no oneDNN) the plain products run. The caches follow a parameter's
version counter and storage (:func:`snapshot`, :func:`unchanged`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.autograd.function import once_differentiable

REDUCED = (torch.bfloat16, torch.float16)


def cacheable(*params: Tensor) -> bool:
    """Whether derived weights of `params` may be cached: not for tensors made
    under `torch.inference_mode`, which keep no version counter (an in-place
    update could not be seen)."""
    return not any(t.is_inference() for t in params)


def autocast_on(t: Tensor) -> bool:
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


def snapshot(*params: Tensor) -> tuple:
    """What identifies the values of `params` for a cache: a detached view of each
    (it pins the storage, so no later tensor can reuse its address) and its
    version."""
    return tuple((t.detach(), _version(t)) for t in params)


def unchanged(snapshot: tuple | None, *params: Tensor) -> bool:
    """Whether `params` still hold the values recorded by :func:`snapshot`: same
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


def onednn_product(x: Tensor, w: Tensor, b: Tensor | None = None) -> Tensor:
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


def onednn_runs(x: Tensor, w: Tensor) -> bool:
    """Whether oneDNN takes the product of `x` with the weight `w`: both fp32 on
    CPU, no autocast, not inside ``torch.compile`` (inductor cannot lower these
    kernels), oneDNN on (``torch.backends.mkldnn.enabled``) and working
    (:func:`_onednn_linear`)."""
    return (
        x.device.type == "cpu"
        and x.dtype == torch.float32
        and w.dtype == torch.float32
        and not autocast_on(x)
        and not torch.compiler.is_compiling()
        and torch.backends.mkldnn.enabled
        and _onednn_linear()
    )


def prepacked(x: Tensor, *params: Tensor) -> bool:
    """Whether a product of `x` with fp32 weights `params` runs on oneDNN's
    prepacked kernels: CPU inference (no autograd, no autocast) with weights
    whose values a cache can follow (:func:`cacheable`)."""
    return (
        not torch.is_grad_enabled() and cacheable(*params) and onednn_runs(x, params[0])
    )


def cached_packed(
    owner: nn.Module, outin: Callable[[], Tensor], *params: Tensor
) -> Tensor:
    """oneDNN's packed copy of the `[out, in]` weight that `outin` gives from
    `params`, cached on `owner` until a parameter changes."""
    cache = owner._packed_cache
    if cache is None or not unchanged(cache[0], *params):
        w = outin().contiguous()
        cache = (
            snapshot(*params),
            torch.ops.mkldnn._reorder_linear_weight(w, PACK_ROWS),
        )
        owner._packed_cache = cache
    return cache[1]


class _OneDNNLinear(torch.autograd.Function):
    """``F.linear(x, w, b)`` (`w` `[out, in]`) with both passes' products on
    oneDNN: fp32 training on CPU, where MKL's products are the slower (2.5-3x
    on an AMD EPYC, ``bench/bench_training.py``). The same values to fp32
    rounding."""

    @staticmethod
    def forward(ctx, x: Tensor, w: Tensor, b: Tensor | None) -> Tensor:  # noqa: D102
        ctx.save_for_backward(x, w)
        ctx.has_bias = b is not None
        y = onednn_product(x, w.contiguous(), b)
        return y if y._base is None else y.clone()  # not a view: in-place ops work

    @staticmethod
    @once_differentiable  # oneDNN's products have no derivative of their own
    def backward(ctx, gy: Tensor) -> tuple[Tensor | None, ...]:  # noqa: D102
        x, w = ctx.saved_tensors
        gy = gy.contiguous()
        gx = gw = None
        if ctx.needs_input_grad[0]:  # gy @ w
            gx = onednn_product(gy, w.t().contiguous())
        if ctx.needs_input_grad[1]:  # gy.T @ x, summed over rows padded too
            rows = _bucket(len(x))
            gyp, xp = _pad_rows(gy, rows), _pad_rows(x, rows)
            gw = onednn_product(gyp.t().contiguous(), xp.t().contiguous())
        gb = gy.sum(0) if ctx.has_bias and ctx.needs_input_grad[2] else None
        return gx, gw, gb


def linear(x: Tensor, weight: Tensor, bias: Tensor | None = None) -> Tensor:
    """``F.linear`` (`weight` `[out, in]`, any layout), its products on oneDNN
    for fp32 on CPU without autocast (:class:`_OneDNNLinear` with autograd,
    one oneDNN product without)."""
    if not onednn_runs(x, weight):
        return F.linear(x, weight, bias)
    x2 = x.reshape(-1, x.shape[-1]).contiguous()
    if torch.is_grad_enabled():
        y = _OneDNNLinear.apply(x2, weight, bias)
    else:
        y = onednn_product(x2, weight.contiguous(), bias)
    return y.view(*x.shape[:-1], weight.shape[0])


#: the rows the packed weights are laid out for (a relocaliser's frame and map,
#: a batch-1 pair); any other number of rows works as well
PACK_ROWS = 32


_CACHES = ("_packed_cache", "_outin_cache", "_fuse_cache")


def state_without_caches(module: nn.Module) -> dict:
    """A module's ``__dict__`` without the weights derived from its parameters
    (made again when needed; oneDNN's packed copies cannot be copied or
    pickled)."""
    state = dict(module.__dict__)
    for key in _CACHES:
        state.pop(key, None)
    return state


def cached_outin(owner: nn.Module, weight: Tensor) -> Tensor:
    """A contiguous `[out, in]` copy of an `[in, out]` weight, cached on `owner`
    until the weight changes."""
    cache = owner._outin_cache
    if cache is None or not unchanged(cache[0], weight):
        cache = (snapshot(weight), weight.t().contiguous())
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
        return state_without_caches(self)

    def forward(self, x: Tensor) -> Tensor:
        """`[*, in]` -> `[*, out]`."""
        w = self.weight
        if w.dtype in REDUCED and not torch.is_grad_enabled() and cacheable(w):
            # bf16/fp16 inference: oneDNN's few-row kernels prefer `[out, in]`
            return F.linear(x, cached_outin(self, self.weight), self.bias)
        x2 = x.reshape(-1, self.in_features)
        if prepacked(x, w):  # fp32 inference: oneDNN's prepacked weight
            packed = cached_packed(self, w.t, w)
            return onednn_product(x2, packed, self.bias).view(
                *x.shape[:-1], self.out_features
            )
        grad = torch.is_grad_enabled()
        if grad:  # a step may follow that no cache can see (a fused optimizer's)
            self._packed_cache = self._outin_cache = None
        if grad and onednn_runs(x, w):  # fp32 training on CPU: oneDNN's products
            y = _OneDNNLinear.apply(x2.contiguous(), w.t(), self.bias)
            return y.view(*x.shape[:-1], self.out_features)
        if self.bias is None:
            y = x2 @ self.weight
        else:
            y = torch.addmm(self.bias, x2, self.weight)
        return y.view(*x.shape[:-1], self.out_features)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, out_features={self.out_features}"
