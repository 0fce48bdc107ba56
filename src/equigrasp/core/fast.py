"""The fast path (``precision="bf16"`` or ``"fast32"``) of the encoder, the velocity field and
the ODE.

The same function as the float32 model, computed with bfloat16 matrix products where they
carry the work and float32 everywhere that rounding would be amplified. On CPUs with AMX or
AVX512-BF16 a bfloat16 matmul runs several times faster than a float32 one; the float32
(and float64) path of :mod:`equigrasp.core.vn` is untouched and stays the reference.

What runs in which precision:

* bfloat16 inputs (float32 accumulation inside the matmul, bfloat16 result): the velocity
  field's hidden VN-Linear maps (layers 2 to 5) and the encoder's final VN-Linear (339 ->
  342 channels). These are nearly all of the multiply-adds of sampling.
* float32: the encoder's EdgeConv maps ``W_a x_j`` and ``(W_b - W_a) x_i`` (their sum over
  an edge cancels to ``W_a (x_j - x_i) + W_b x_i`` for close neighbours, which a bfloat16
  result would not resolve), the kNN distances (one matmul) and selection, every
  VN-LeakyReLU (dot products, norms, division), the mean over neighbours and points, the
  field's first layer (pose, moment and time channels: 8 inputs) and output map (2
  outputs), the Lie-group updates (exponential maps, ``dexp^{-1}``, the Runge-Kutta sums)
  and the guidance mix.

The velocity field's first layer folds the time channel into its weights: at a fixed time
``t`` the lifting layer's contribution ``t (T w_l + z w_z) w_t`` is linear in the pose, so
``[T | M T] @ W(t) + b(t)`` with ``W(t) = W_pose + t w_l w_t^T`` computes the pose, moment
and time parts of both guidance branches in one small matmul.

Everything here is differentiable (training with ``precision="bf16"`` uses the same
functions); the per-edge work of the encoder goes through the chunked, recomputing
:class:`~equigrasp.core.vn._DecomposedEdge` in float32 (with a backward in fewer passes),
and the VN-LeakyReLUs of the field have a fused backward (:class:`_VNLeakyReLU`).

``precision="fast32"`` runs these same functions with ``low=torch.float32``: every matmul
in float32, the float32 function up to rounding. On CPUs that emulate bfloat16 it keeps what
the path gains besides bfloat16, the fused and (with :func:`compile_encoder`) compiled
kernels.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from equigrasp.core import vn
from equigrasp.core.flow import SOLVERS

__all__ = [
    "PRECISIONS",
    "FieldWeights",
    "check_precision",
    "compile_encoder",
    "compile_field",
    "cpu_has_bf16",
    "encode",
    "field_forward",
    "guided_field",
    "integrate",
    "knn",
    "matmul_dtype",
    "native_bf16",
    "so3_exp",
]

#: ``full``: the parameters' own dtype (float32 or float64; the reference);
#: ``bf16``: this module with bfloat16 matmuls (float32 models only);
#: ``fast32``: this module with every matmul in float32 (float32 models only): the fused,
#: chunked kernels without bfloat16's rounding, for CPUs that emulate bfloat16 (with
#: :func:`compile_encoder` a training step measured 1.4-2.0x faster than ``full`` on an
#: AVX2 CPU, docs/speed.md).
PRECISIONS = ("full", "bf16", "fast32")

#: Per-edge elements per chunk of points in the fast encoder, per thread (1 MB of float32:
#: the gathered edge features of a thread's share of a chunk stay in its core's 2 MB L2
#: cache through the ~10 passes of the VN-LeakyReLU and the mean). On one thread the float32
#: path's 4 MB chunks measured 1.5x slower on the encoder and 0.5 MB chunks no faster; a
#: chunk grows with the thread count so that every kernel still splits into ~1 MB parts
#: (smaller ones cost more in thread synchronisation than they save).
CHUNK_ELEMENTS = 1 << 18


#: The same with :func:`compile_encoder`: a compiled chunk kernel makes one pass over its
#: edges instead of ~10, so cache size no longer bounds the chunk and fewer, larger chunks
#: save per-call overhead (a bf16 training step measured 1.3x faster at 4 MB than at 1 MB,
#: and no faster at 16 MB).
COMPILED_CHUNK_ELEMENTS = 1 << 20


def _chunk_elements(chunk_elements: int | None) -> int:
    if chunk_elements is None:
        per_thread = COMPILED_CHUNK_ELEMENTS if _EDGE_KERNELS["compiled"] else CHUNK_ELEMENTS
        return per_thread * max(1, torch.get_num_threads())
    return chunk_elements


BF16 = torch.bfloat16

#: The matmul dtype of each fast-path precision (``full`` has none: it is the reference path).
MATMUL_DTYPES = {"bf16": BF16, "fast32": torch.float32}


def matmul_dtype(precision: str) -> torch.dtype | None:
    """The fast path's matmul dtype for a checked ``precision``; ``None`` for ``full``."""
    return None if precision == "full" else MATMUL_DTYPES[precision]


#: CPU feature flags (``/proc/cpuinfo``) that mean native bfloat16 matrix products: x86's
#: AMX-BF16 and AVX512-BF16, arm64's BF16.
BF16_CPU_FLAGS = ("amx_bf16", "avx512_bf16", "bf16")


def cpu_has_bf16(cpuinfo: str) -> bool:
    """Whether a ``/proc/cpuinfo`` text lists a native bfloat16 instruction set
    (:data:`BF16_CPU_FLAGS` on its first ``flags`` or ``Features`` line)."""
    for line in cpuinfo.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() in ("flags", "Features"):
            return any(flag in value.split() for flag in BF16_CPU_FLAGS)
    return False


@functools.cache
def native_bf16() -> bool | None:
    """Whether this machine's CPU multiplies bfloat16 natively; ``None`` where it cannot
    tell (no readable ``/proc/cpuinfo``). Without it PyTorch emulates bfloat16 matmuls,
    several times slower than float32 ones, and the bf16 path loses its point."""
    try:
        return cpu_has_bf16(Path("/proc/cpuinfo").read_text())
    except OSError:
        return None


_WARNED_SLOW_BF16 = [False]


def check_precision(
    precision: str,
    dtype: torch.dtype,
    name: str = "precision",
    device: torch.device | None = None,
    allowed: Sequence[str] = PRECISIONS,
) -> str:
    """Validate ``precision`` (one of ``allowed``) for a model whose parameters have
    ``dtype`` (on ``device``, default the CPU); returns it. ``bf16`` on a CPU without native
    bfloat16 matmuls (:func:`native_bf16` is ``False``) warns once per process: it runs, but
    can be slower than float32 there."""
    if precision not in allowed:
        raise ValueError(f"{name} must be one of {tuple(allowed)}, got {precision!r}")
    if precision != "full" and dtype != torch.float32:
        raise ValueError(f"{name}={precision!r} needs a float32 model, this one is {dtype}")
    on_cpu = device is None or torch.device(device).type == "cpu"
    if precision == "bf16" and on_cpu and not _WARNED_SLOW_BF16[0] and native_bf16() is False:
        _WARNED_SLOW_BF16[0] = True
        hint = "'fast32' is the same path in float32" if "fast32" in allowed else "use 'full'"
        warnings.warn(
            f"{name}='bf16' on a CPU without native bfloat16 matmuls (no AMX-BF16 or "
            "AVX512-BF16 in /proc/cpuinfo): they are emulated, and the bf16 path can be "
            f"slower than float32 here; {hint} (docs/speed.md)",
            RuntimeWarning,
            stacklevel=3,
        )
    return precision


def activate(h: Tensor, c_out: int, slope: float, eps: float) -> Tensor:
    """VN-LeakyReLU of a stacked float32 pre-activation ``h (..., 3, C + C_dir)``
    (:func:`equigrasp.core.vn.vn_leaky_relu` of its two parts) -> ``(..., 3, C)``.

    With autograd, through :class:`_VNLeakyReLU` (one hand-written backward instead of
    autograd's dozen kernels, most of them zero-filled gradients of slices).
    """
    if torch.is_grad_enabled() and h.requires_grad:
        return _VNLeakyReLU.apply(h, c_out, slope, eps)
    return vn.vn_leaky_relu(h[..., :c_out], h[..., c_out:], slope, eps)


class _VNLeakyReLU(torch.autograd.Function):
    """VN-LeakyReLU of ``h = [q | d]`` with a fused backward (``d``: ``C`` or 1 channels).

    ``out = q - c s d`` with ``s = min(<q, d>, 0) / (|d|^2 + eps)``, ``c = 1 - slope``;
    for the gradient ``G`` of ``out``: ``dq = G - c r d``, ``dd = -c (s G + r q - 2 r s d)``
    with ``r = [<q, d> < 0] <G, d> / (|d|^2 + eps)`` (summed over channels for a shared
    direction). The same formulas as :class:`~equigrasp.core.vn._DecomposedEdge`.
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: torch.autograd.function.FunctionCtx, h: Tensor, c_out: int, slope: float, eps: float
    ) -> Tensor:
        q, d = h[..., :c_out], h[..., c_out:]
        den = vn._vdot(d, d).add_(eps)
        s = vn._vdot(q, d).clamp_(max=0.0).div_(den)
        ctx.save_for_backward(h, s, den)
        ctx.consts = (c_out, 1.0 - slope)
        return torch.addcmul(q, s.unsqueeze(-2), d, value=-(1.0 - slope))

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(  # type: ignore[override]
        ctx: torch.autograd.function.FunctionCtx, grad: Tensor
    ) -> tuple[Tensor | None, ...]:
        h, s, den = ctx.saved_tensors
        c_out, c = ctx.consts
        q, d = h[..., :c_out], h[..., c_out:]
        r = vn._vdot(grad, d).div_(den).mul_(s < 0)  # (..., C)
        dh = torch.empty_like(h)
        dq, dd = dh[..., :c_out], dh[..., c_out:]
        torch.addcmul(grad, r.unsqueeze(-2), d, value=-c, out=dq)
        # -c (s G + r q - 2 r s d), per output channel
        part = torch.mul(grad, s.unsqueeze(-2)).addcmul_(q, r.unsqueeze(-2))
        part.addcmul_(d, (r * s).unsqueeze(-2), value=-2.0)
        if d.shape[-1] != c_out:  # one shared direction
            part = part.sum(-1, keepdim=True)
        torch.mul(part, -c, out=dd)
        return dh, None, None, None


# ---------------------------------------------------------------------------------- encoder
def knn(feat: Tensor, k: int) -> Tensor:
    """``k`` nearest neighbours (self included): ``feat (B, N, D)`` -> ``(B, N, k)``.

    Float32 distances (float64 for float64 input).
    Distances up to a per-row constant, ``|b|^2 - 2 a.b`` (one batched matmul; the
    ``|a|^2`` term does not change a row's ranking), selected with
    :func:`~equigrasp.core.vn.select_nearest` on the CPU and ``topk`` elsewhere.
    """
    feat = feat.detach()
    if feat.dtype != torch.float64:
        feat = feat.float()
    sq = (feat * feat).sum(-1)
    dist = torch.baddbmm(sq.unsqueeze(-2), feat, feat.transpose(-1, -2), alpha=-2.0)
    if dist.device.type == "cpu":
        return vn.select_nearest(dist, k)
    return dist.topk(k, dim=-1, largest=False, sorted=False).indices


def _edge_chunk_backward(
    src: Tensor, center: Tensor, rows: Tensor, grad: Tensor, c_out: int, c: float, eps: float
) -> Tensor:
    """:func:`equigrasp.core.vn._edge_chunk_backward` in fewer passes, halves swapped.

    Returns ``(m, k, 3, 2C)`` holding ``[dd | dq]`` (the gradient w.r.t. ``d`` is written over
    ``q`` and that w.r.t. ``q`` over ``d``, so neither needs a temporary or a copy).
    """
    m, k = rows.shape
    g = src.index_select(0, rows.reshape(-1)).view(m, k, 3, src.shape[-1])
    g += center.unsqueeze(1)
    q, d = g[..., :c_out], g[..., c_out:]
    gk = (grad * (1.0 / k)).unsqueeze(1)  # (m, 1, 3, C)
    den = vn._vdot(d, d).add_(eps)
    sc = vn._vdot(q, d).clamp_(max=0.0).div_(den)  # s
    rc = vn._vdot(gk, d).div_(den).mul_(sc < 0).mul_(c)  # c r
    # q <- 2 c r s d - c r q - c s G/k = dd, then d <- G/k - c r d = dq
    q.mul_(rc.neg().unsqueeze(2))
    q.addcmul_(d, (2.0 * rc * sc).unsqueeze(2))
    q.addcmul_(gk, sc.unsqueeze(2), value=-c)
    torch.addcmul(gk, rc.unsqueeze(2), d, value=-1.0, out=d)
    return g


def _edge_chunk_backward_pure(
    src: Tensor, center: Tensor, rows: Tensor, grad: Tensor, c_out: int, c: float, eps: float
) -> tuple[Tensor, Tensor]:
    """Out-of-place :func:`_edge_chunk_backward` and its sum over the ``k`` neighbours:
    ``(m, k, 3, 2C)`` and ``(m, 3, 2C)``, halves swapped (what ``torch.compile`` is given)."""
    m, k = rows.shape
    g = src.index_select(0, rows.reshape(-1)).view(m, k, 3, src.shape[-1]) + center.unsqueeze(1)
    q, d = g[..., :c_out], g[..., c_out:]
    gk = (grad * (1.0 / k)).unsqueeze(1)
    den = (d * d).sum(2) + eps
    sc = (q * d).sum(2).clamp(max=0.0) / den
    rc = (gk * d).sum(2) / den * (sc < 0) * c
    dd = (2.0 * rc * sc).unsqueeze(2) * d - rc.unsqueeze(2) * q - c * sc.unsqueeze(2) * gk
    dq = gk - rc.unsqueeze(2) * d
    out = torch.cat((dd, dq), -1)
    return out, out.sum(1)


def _edge_backward_eager(*args: object) -> tuple[Tensor, Tensor]:
    g = _edge_chunk_backward(*args)  # type: ignore[arg-type]
    return g, g.sum(1)


# The fast path's backward chunk kernel; :func:`compile_encoder` swaps in a compiled one.
_EDGE_KERNELS: dict[str, Any] = {"backward": _edge_backward_eager, "compiled": False}


def compile_encoder(enable: bool = True) -> None:
    """Run the encoder's per-edge chunk kernels ``torch.compile``'d (opt-in; both paths).

    Forward and backward, in the reference path (:func:`equigrasp.core.vn.compile_kernels`)
    and in this module's, with larger chunks (:data:`COMPILED_CHUNK_ELEMENTS`). Each kernel
    becomes one fused loop over a chunk's edges. The first calls pay a one-off compilation
    (tens of seconds; cached on disk by PyTorch) and need a C++ compiler. The function is
    the same up to rounding (the tests check it in float64). ``compile_encoder(False)``
    returns to eager.
    """
    vn.compile_kernels(enable)
    if enable:
        _EDGE_KERNELS["backward"] = torch.compile(_edge_chunk_backward_pure, dynamic=True)
    else:
        _EDGE_KERNELS["backward"] = _edge_backward_eager
    _EDGE_KERNELS["compiled"] = bool(enable)


class _FastEdge(vn._DecomposedEdge):
    """:class:`~equigrasp.core.vn._DecomposedEdge` with :func:`_edge_chunk_backward`."""

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(  # type: ignore[override]
        ctx: torch.autograd.function.FunctionCtx, grad: Tensor
    ) -> tuple[Tensor | None, ...]:
        src, center, rows = ctx.saved_tensors
        c_out, slope, eps, step = ctx.consts
        c = 1.0 - slope
        d_src = torch.zeros_like(src)  # halves swapped: [d | q]
        d_center = torch.empty_like(center)
        for s in range(0, src.shape[0], step):
            e = min(s + step, src.shape[0])
            r_c = rows[s:e].reshape(-1)
            g, g_sum = _EDGE_KERNELS["backward"](
                src, center[s:e], rows[s:e], grad[s:e], c_out, c, eps
            )
            d_center[s:e] = g_sum.roll(c_out - g.shape[-1], -1)
            d_src.index_add_(0, r_c, g.view(len(r_c), 3, -1))
        return d_src.roll(c_out - src.shape[-1], -1), d_center, None, None, None, None, None


def edge_conv(
    block: vn.EdgeConv, feat: Tensor, idx: Tensor, chunk_elements: int | None = None
) -> Tensor:
    """A VN EdgeConv block in the decomposed form, float32: ``feat (B, N, 3, C)``,
    ``idx (B, N, k)`` -> ``(B, N, 3, C')``.

    Unlike :class:`~equigrasp.core.vn.EdgeConv` the first block (one input channel) also
    uses the decomposed form (its per-edge form exists for exact float32 gradients).
    ``chunk_elements``: per-edge elements per chunk (default :data:`CHUNK_ELEMENTS` per
    thread).
    """
    B, N, _, C = feat.shape
    k = idx.shape[-1]
    rows = (idx + N * torch.arange(B, device=idx.device).view(B, 1, 1)).reshape(B * N, k)
    flat = feat.reshape(B * N, 3, C)
    layer = block.layer
    Wab = layer.stacked()
    Wa, Wb = Wab[:, :C], Wab[:, C:]
    src = flat @ Wa.t()
    center = flat @ (Wb - Wa).t()
    c_out, slope, eps = layer.c_out, layer.slope, layer.eps
    step = max(1, _chunk_elements(chunk_elements) // (k * 3 * Wab.shape[0]))
    if torch.is_grad_enabled() and center.requires_grad:
        out = _FastEdge.apply(src, center, rows, c_out, slope, eps, step)
    else:
        out = src.new_empty(B * N, 3, c_out)
        for s in range(0, B * N, step):
            e = min(s + step, B * N)
            out[s:e] = vn._KERNELS["edge"](src, center[s:e], rows[s:e], c_out, slope, eps)
    return out.view(B, N, 3, c_out)


def encode(
    encoder: vn.VNDGCNNEncoder,
    points: Tensor,
    graphs: Sequence[Tensor] | None = None,
    chunk_elements: int | None = None,
    low: torch.dtype = BF16,
) -> tuple[Tensor, list[Tensor]]:
    """:meth:`~equigrasp.core.vn.VNDGCNNEncoder.forward` on the fast path.

    ``points (B, N, 3)`` centred and scaled, float32; ``graphs`` optional kNN indices per
    block; ``chunk_elements`` see :func:`edge_conv`; ``low``: the dtype of the final layer's
    matmul (the parameters' dtype computes the reference function exactly, up to rounding).
    Returns ``z (B, 3, C)`` in the points' dtype and the graphs used.
    """
    B, N, _ = points.shape
    feat = points.unsqueeze(-1)
    outs: list[Tensor] = []
    used: list[Tensor] = []
    for i, block in enumerate(encoder.blocks):
        idx = graphs[i] if graphs is not None else knn(feat.reshape(B, N, -1), encoder.k)
        used.append(idx)
        feat = edge_conv(block, feat, idx, chunk_elements)
        outs.append(feat)
    final = encoder.final
    h = (torch.cat(outs, -1).to(low) @ final.stacked().t().to(low)).to(points.dtype)
    feat = activate(h, final.c_out, final.slope, final.eps)
    return feat.mean(1), used


# ------------------------------------------------------------------------------------ field
@dataclass
class FieldWeights:
    """The velocity field's weights laid out for the fast path (one set per call).

    ``first (8, 2 H1 + 1)``: rows ``R_1, R_2, R_3, x`` then the four moment channels
    ``M R_1 ... M x`` (zero without moment channels); columns: the first layer's stacked
    ``[W; U]``, then the lifting layer. ``time (2 H1,)``: the first layer's time-channel
    column. ``hidden``: ``[W; U]^T`` of layers 2..L in ``low`` (bfloat16), then the output
    map's ``(H_L, 2)`` in the parameters' dtype (two output channels: no work to save).
    """

    first: Tensor
    time: Tensor
    hidden: list[Tensor]
    layers: list[vn.VNLinearLeakyReLU]
    low: torch.dtype

    @classmethod
    def of(cls, field: vn.VelocityField, low: torch.dtype = BF16) -> FieldWeights:
        """Gather (differentiably) from ``field``."""
        Cz = field.z_channels
        w0 = field.layers[0].stacked()  # (2 H1, Cz + 5)
        pose = torch.cat((w0[:, Cz : Cz + 4].t(), field.lift.weight[:, Cz:].t()), 1)
        # (4, 2 H1 + 1), zeros without moment channels
        mom = field.moment_weight.t() if field.moments else pose.new_zeros(pose.shape)
        hidden = [layer.stacked().t().contiguous().to(low) for layer in field.layers[1:]]
        hidden.append(field.out.weight.t())
        return cls(torch.cat((pose, mom), 0), w0[:, Cz + 4], hidden, list(field.layers), low)

    def finish(self, h0: Tensor) -> tuple[Tensor, Tensor]:
        """First-layer pre-activation ``h0 (..., 3, 2 H1)`` -> ``w, v (..., 3)`` (its dtype).

        Without autograd this runs the ``torch.compile``'d version after
        :func:`compile_field`.
        """
        consts = tuple((la.c_out, la.slope, la.eps) for la in self.layers)
        fn = _COMPILED.get("finish") if not torch.is_grad_enabled() else None
        return (fn or _finish)(h0, self.hidden, consts, self.low)


def _finish(
    h0: Tensor, hidden: list[Tensor], consts: tuple[tuple[int, float, float], ...], low: torch.dtype
) -> tuple[Tensor, Tensor]:
    """:meth:`FieldWeights.finish` as a plain function (what ``torch.compile`` is given)."""
    h = activate(h0, *consts[0])
    for mat, c in zip(hidden[:-1], consts[1:], strict=True):
        h = activate((h.to(low) @ mat).to(h0.dtype), *c)
    out = h @ hidden[-1]
    return out[..., 0], out[..., 1]


_COMPILED: dict[str, Callable[..., tuple[Tensor, Tensor]]] = {}


def compile_field(enable: bool = True) -> None:
    """Sample with a ``torch.compile``'d field (hidden layers and nonlinearities; opt-in).

    Fuses each VN-LeakyReLU and the dtype conversions around the matmuls into single loops
    (measured 1.5x per field evaluation at 100 grasps, 2.7x at 333-500). The first call pays
    a one-off compilation (one to two minutes on a 2-core CPU; shapes are dynamic, so other
    grasp counts do not recompile) and needs a C++ compiler; training stays eager.
    ``compile_field(False)`` returns to eager.
    """
    if enable:
        _COMPILED["finish"] = torch.compile(_finish, dynamic=True)
    else:
        _COMPILED.pop("finish", None)


def field_forward(
    field: vn.VelocityField,
    t: Tensor,
    pose: Tensor,
    cond: vn.FieldCondition,
    low: torch.dtype = BF16,
) -> tuple[Tensor, Tensor]:
    """:meth:`~equigrasp.core.vn.VelocityField.forward` on the fast path (per-row times).

    ``t (M,)``, ``pose (M, 3, 4)``, ``cond`` per row (``first (M, 3, 2 H1)``, ``lift
    (M, 3, 1)``, ``moment (M, 3, 3)`` or ``None``); ``low``: the hidden layers' matmul
    dtype. Returns ``w, v (M, 3)`` in the pose's dtype.
    """
    fw = FieldWeights.of(field, low)
    if cond.moment is not None:
        x8 = torch.cat((pose, cond.moment @ pose), -1)
        pre = x8 @ fw.first
    else:
        pre = pose @ fw.first[:4]
    lift = (pre[..., -1:] + cond.lift) * t.view(-1, 1, 1)
    h0 = torch.addcmul(pre[..., :-1] + cond.first, lift, fw.time)
    return fw.finish(h0)


def guided_field(
    field: vn.VelocityField,
    cond: vn.FieldCondition,
    beta: float,
    chunk: int = 512,
    low: torch.dtype = BF16,
) -> Callable[[float, Tensor, Tensor], tuple[Tensor, Tensor]]:
    """The guided field ``(1 - beta) u(null) + beta u(P)`` over ``(B, n)`` poses (no grad).

    ``cond``: :meth:`~equigrasp.core.vn.VelocityField.condition` of ``z (B, 3, C_z)``
    (``first (B, 3, 2 H1)``, ``lift (B, 3, 1)``, ``moment (B, 3, 3)`` or ``None``). Both
    branches go through the hidden layers in one batch, ``chunk`` grasps (over all clouds) at
    a time (their elementwise work then stays in cache); ``low``: the hidden layers' matmul
    dtype.
    """
    fw = FieldWeights.of(field, low)
    first_z = cond.first.unsqueeze(1)  # (B, 1, 3, 2 H1)
    lift_z = cond.lift.unsqueeze(1)  # (B, 1, 3, 1)
    mom = None if cond.moment is None else cond.moment.unsqueeze(1)  # (B, 1, 3, 3)
    wt = fw.time

    def weights(t: float) -> tuple[Tensor, Tensor]:
        # W(t) (8, 2 H1): pose then moment rows; b(t) (B, 1, 3, 2 H1): the z part
        w = torch.addr(fw.first[:, :-1], fw.first[:, -1], wt, alpha=t)
        b = torch.addcmul(first_z, lift_z, wt, value=t)
        return w, b

    def u1(w: Tensor, b: Tensor, R: Tensor, x: Tensor) -> tuple[Tensor, Tensor]:
        pose = torch.cat((R, x.unsqueeze(-1)), -1)  # (B, n, 3, 4)
        if beta == 0.0:
            return fw.finish(pose @ w[:4])
        if mom is None:
            hc = torch.matmul(pose, w[:4]).add_(b)
        else:
            hc = torch.cat((pose, mom @ pose), -1) @ w
            hc += b
        if beta == 1.0:
            return fw.finish(hc)
        h0 = torch.stack((hc, pose @ w[:4]))
        wv, vv = fw.finish(h0)
        return torch.lerp(wv[1], wv[0], beta), torch.lerp(vv[1], vv[0], beta)

    def u(t: float, R: Tensor, x: Tensor) -> tuple[Tensor, Tensor]:
        w, b = weights(float(t))
        B, n = R.shape[:2]
        step = max(1, chunk // B)
        if n <= step:
            return u1(w, b, R, x)
        parts = [u1(w, b, R[:, s : s + step], x[:, s : s + step]) for s in range(0, n, step)]
        return torch.cat([p[0] for p in parts], 1), torch.cat([p[1] for p in parts], 1)

    return u


# -------------------------------------------------------------------------------------- ODE
def so3_exp(w: Tensor) -> Tensor:
    """Exponential map ``(..., 3) -> (..., 3, 3)``: ``cos t I + sinc(t) [w] + B(t) w w^T``.

    ``t = |w|``, ``B(t) = (1 - cos t) / t^2 = sinc(t / 2)^2 / 2`` (finite at 0), in a few
    kernels (the reference :func:`equigrasp.core.lie.so3_exp` goes through roma's general
    Rodrigues code).
    """
    th2 = (w * w).sum(-1, keepdim=True)  # (..., 1)
    th = th2.sqrt()
    a = torch.sinc(th * (1.0 / torch.pi))  # sin t / t
    half = torch.sinc(th * (0.5 / torch.pi))
    b = 0.5 * half * half  # (1 - cos t) / t^2
    cos = 1.0 - b * th2
    # [w]_x flattened row-major: (0, -w3, w2, w3, 0, -w1, -w2, w1, 0)
    zero = torch.zeros_like(w[..., :1])
    w1, w2, w3 = w[..., 0:1], w[..., 1:2], w[..., 2:3]
    K = torch.cat((zero, -w3, w2, w3, zero, -w1, -w2, w1, zero), -1)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).reshape(9)
    R = (b.unsqueeze(-1) * w.unsqueeze(-1)) * w.unsqueeze(-2)  # B w w^T
    R = R.reshape(*w.shape[:-1], 9).addcmul_(a, K).addcmul_(cos, eye)
    return R.reshape(*w.shape[:-1], 3, 3)


def _dexpinv(theta: Tensor, v: Tensor) -> Tensor:
    tv = torch.linalg.cross(theta, v, dim=-1)
    return (v - 0.5 * tv).add_(torch.linalg.cross(theta, tv, dim=-1), alpha=1.0 / 12.0)


def integrate(
    field: Callable[[float, Tensor, Tensor], tuple[Tensor, Tensor]],
    R0: Tensor,
    x0: Tensor,
    steps: int = 20,
    solver: str = "rkmk4",
) -> tuple[Tensor, Tensor]:
    """:func:`equigrasp.core.flow.integrate` on ``[0, 1]`` with :func:`so3_exp` (float32).

    The same Lie-Euler and RKMK4 schemes; ``R0 (..., 3, 3)``, ``x0 (..., 3)``.
    """
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; expected one of {SOLVERS}")
    h = 1.0 / steps
    R, x = R0, x0
    for i in range(steps):
        t = i * h
        w1, v1 = field(t, R, x)
        if solver == "euler":
            R, x = so3_exp(h * w1) @ R, torch.add(x, v1, alpha=h)
            continue
        k1 = h * w1
        th = 0.5 * k1
        w2, v2 = field(t + 0.5 * h, so3_exp(th) @ R, torch.add(x, v1, alpha=0.5 * h))
        k2 = h * _dexpinv(th, w2)
        th = 0.5 * k2
        w3, v3 = field(t + 0.5 * h, so3_exp(th) @ R, torch.add(x, v2, alpha=0.5 * h))
        k3 = h * _dexpinv(th, w3)
        w4, v4 = field(t + h, so3_exp(k3) @ R, torch.add(x, v3, alpha=h))
        k4 = h * _dexpinv(k3, w4)
        theta = (k1 + k4).add_(k2 + k3, alpha=2.0).mul_(1.0 / 6.0)
        vsum = (v1 + v4).add_(v2 + v3, alpha=2.0)
        R, x = so3_exp(theta) @ R, torch.add(x, vsum, alpha=h / 6.0)
    return R, x
