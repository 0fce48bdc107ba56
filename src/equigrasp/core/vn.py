"""Vector-Neuron (VN) layers, the VN-DGCNN point encoder and the VN-MLP velocity field.

Layout. A VN feature of C channels is a list of C three-dimensional vectors. Internally
features are stored *channels last*, ``(..., 3, C)``: the spatial axis comes before the
channel axis, so a VN-Linear map is one matrix product over the last axis and a rotation
``R`` acts as ``R @ V``. (The paper writes features as ``(C, 3)``; ``z`` is returned to
users in that layout by :meth:`equigrasp.core.model.EquiGraspFlow.encode`.)

Fast paths (the same function, computed faster):

* An EdgeConv's VN maps act on the edge feature ``[x_j - x_i, x_i]`` linearly, so
  ``W [x_j - x_i; x_i] = W_a x_j + (W_b - W_a) x_i``. Both matrices are applied to the
  ``N`` points once and the result is gathered for the ``N k`` edges; only the elementwise
  nonlinearity and the mean over neighbours are per edge. The first block (one input
  channel) keeps the per-edge form: it is cheap there and keeps float32 gradients exact.
* The per-edge part runs in chunks of points (bounded memory, cache friendly); in training
  each chunk is checkpointed so the per-edge tensors are never all held for backward.
* kNN uses ``|a|^2 + |b|^2 - 2 a.b`` (one batched matmul) and, on the CPU, numpy's
  ``argpartition`` over row blocks in parallel threads (:func:`select_nearest`).
* The velocity field splits its first layer and the lifting layer into a part that depends
  on the cloud code ``z`` (computed once per cloud by :meth:`VelocityField.condition`) and
  a part that depends on the pose and time.

The plain per-edge reference used to check all this lives in ``tests/core/reference.py``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn
from torch.utils.checkpoint import checkpoint

__all__ = [
    "EdgeConv",
    "FieldCondition",
    "VNDGCNNEncoder",
    "VNLinear",
    "VNLinearLeakyReLU",
    "VelocityField",
    "knn",
    "vn_leaky_relu",
]


def _vdot(a: Tensor, b: Tensor) -> Tensor:
    """Dot product over the spatial axis ``-2`` of ``(..., 3, C)`` tensors -> ``(..., C)``.

    Three fused multiply-adds on ``(..., C)`` slices: no ``(..., 3, C)`` temporary.
    """
    out = a[..., 0, :] * b[..., 0, :]
    out = out.addcmul_(a[..., 1, :], b[..., 1, :])
    return out.addcmul_(a[..., 2, :], b[..., 2, :])


def vn_leaky_relu(q: Tensor, d: Tensor, slope: float = 0.2, eps: float = 1e-6) -> Tensor:
    """VN-LeakyReLU of features ``q (..., 3, C)`` with directions ``d (..., 3, C or 1)``.

    ``out = slope q + (1 - slope) (q if <q, d> >= 0 else q - <q, d> / (|d|^2 + eps) d)``,
    written as ``q - (1 - slope) min(<q, d>, 0) / (|d|^2 + eps) d``.
    """
    if torch.is_grad_enabled() and (q.requires_grad or d.requires_grad):
        coef = _vdot(q, d).clamp(max=0.0) / (_vdot(d, d) + eps)
    else:
        coef = _vdot(q, d).clamp_(max=0.0).div_(_vdot(d, d).add_(eps))
    return torch.addcmul(q, coef.unsqueeze(-2), d, value=-(1.0 - slope))


def _init_weight(weight: Tensor, fan_in: int) -> None:
    bound = 1.0 / math.sqrt(fan_in)
    nn.init.uniform_(weight, -bound, bound)


class VNLinear(nn.Module):
    """VN-Linear ``V -> W V`` (no bias): ``(..., 3, C_in) -> (..., 3, C_out)``."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(c_out, c_in))
        _init_weight(self.weight, c_in)

    def forward(self, x: Tensor) -> Tensor:
        """``x (..., 3, C_in) -> (..., 3, C_out)``."""
        return x @ self.weight.t()


class VNLinearLeakyReLU(nn.Module):
    """VN-Linear followed by VN-LeakyReLU: ``q = W V``, ``d = U V``, ``out = leaky(q, d)``.

    ``shared=True`` uses one direction for all output channels (``U`` is ``(1, C_in)``),
    otherwise one per channel (``U`` is ``(C_out, C_in)``).
    """

    def __init__(
        self, c_in: int, c_out: int, shared: bool = False, slope: float = 0.2, eps: float = 1e-6
    ) -> None:
        super().__init__()
        self.c_out = c_out
        self.slope = slope
        self.eps = eps
        self.weight = nn.Parameter(torch.empty(c_out, c_in))
        self.direction = nn.Parameter(torch.empty(1 if shared else c_out, c_in))
        _init_weight(self.weight, c_in)
        _init_weight(self.direction, c_in)

    def stacked(self) -> Tensor:
        """``[W; U]`` as one ``(C_out + C_dir, C_in)`` matrix (one matmul for both)."""
        return torch.cat((self.weight, self.direction), 0)

    def activate(self, qd: Tensor) -> Tensor:
        """Nonlinearity of a stacked pre-activation ``(..., 3, C_out + C_dir)``."""
        q, d = qd.split((self.c_out, qd.shape[-1] - self.c_out), dim=-1)
        return vn_leaky_relu(q, d, self.slope, self.eps)

    def forward(self, x: Tensor) -> Tensor:
        """``x (..., 3, C_in) -> (..., 3, C_out)``."""
        return self.activate(x @ self.stacked().t())


def knn(feat: Tensor, k: int) -> Tensor:
    """Indices of the ``k`` nearest points (self included) in feature space.

    ``feat (B, N, D)`` -> ``(B, N, k)`` int64 (in no particular order), from
    ``|a|^2 + |b|^2 - 2 a.b`` (one batched matmul). On the CPU the distances are computed
    in float64 whatever the input's precision (in float32 the expanded formula loses small
    distances to cancellation, which makes near-ties, and so graph flips between rotated
    copies of a cloud, far more frequent) and the selection is numpy's ``argpartition``
    (about 2x faster than ``topk`` here); elsewhere ``topk``.
    """
    if feat.device.type == "cpu":
        feat = feat.detach().double()
    sq = (feat * feat).sum(-1)
    dist = torch.baddbmm(
        sq.unsqueeze(-1) + sq.unsqueeze(-2), feat, feat.transpose(-1, -2), alpha=-2.0
    )
    if dist.device.type == "cpu":
        return select_nearest(dist, k)
    return dist.topk(k, dim=-1, largest=False, sorted=False).indices


#: Rows of distances per thread below which :func:`select_nearest` stays on one thread.
SELECT_ROWS_PER_THREAD = 256
_SELECT_POOL: list[tuple[int, int, ThreadPoolExecutor]] = []  # (pid, workers, pool)


def _select_pool(workers: int) -> ThreadPoolExecutor:
    """A thread pool of ``workers`` threads for this process (remade after a fork or when
    the thread count changes)."""
    key = (os.getpid(), workers)
    if not _SELECT_POOL or _SELECT_POOL[0][:2] != key:
        if _SELECT_POOL and _SELECT_POOL[0][0] == key[0]:
            _SELECT_POOL[0][2].shutdown(wait=False)
        _SELECT_POOL[:] = [(*key, ThreadPoolExecutor(workers))]
    return _SELECT_POOL[0][2]


def select_nearest(dist: Tensor, k: int) -> Tensor:
    """The ``k`` smallest entries of each row of a CPU tensor ``dist (..., N)``, as indices
    ``(..., k)`` int64 in no particular order (numpy's ``argpartition``).

    The rows are split into blocks over :func:`torch.get_num_threads` threads (numpy
    releases the GIL while it selects); each row's selection is computed as on one thread,
    so the result does not depend on the thread count.
    """
    rows = dist.numpy().reshape(-1, dist.shape[-1])
    threads = min(torch.get_num_threads(), rows.shape[0] // SELECT_ROWS_PER_THREAD)
    if threads <= 1:
        idx = np.ascontiguousarray(np.argpartition(rows, k - 1, axis=-1)[:, :k])
    else:
        blocks = np.array_split(rows, threads)
        parts = _select_pool(threads).map(
            lambda a: np.argpartition(a, k - 1, axis=-1)[:, :k], blocks
        )
        idx = np.concatenate(list(parts))
    return torch.from_numpy(idx).long().view(*dist.shape[:-1], k)


def _leaky_mean(qd: Tensor, c_out: int, slope: float, eps: float) -> Tensor:
    """VN-LeakyReLU of per-edge ``qd (m, k, 3, 2C)`` (``[q | d]``) and mean over k.

    Without autograd the work is done in place on ``qd`` (which is a fresh gather).
    """
    k = qd.shape[1]
    q, d = qd[..., :c_out], qd[..., c_out:]
    if torch.is_grad_enabled() and qd.requires_grad:
        coef = _vdot(q, d).clamp(max=0.0) / (_vdot(d, d) + eps)
        acc = q.sum(1) - (1.0 - slope) * (coef.unsqueeze(2) * d).sum(1)
        return acc / k
    coef = _vdot(q, d).clamp_(max=0.0).div_(_vdot(d, d).add_(eps)).mul_((1.0 - slope) / k)
    out = q.sum(1).mul_(1.0 / k)
    return out.sub_(d.mul_(coef.unsqueeze(2)).sum(1))


def _edge_chunk(
    src: Tensor, center: Tensor, rows: Tensor, c_out: int, slope: float, eps: float
) -> Tensor:
    """Decomposed EdgeConv for one chunk of ``m`` points (no autograd; in place).

    ``src (B*N, 3, 2C)``: ``[W_a; U_a] x_j`` for every point; ``center (m, 3, 2C)``:
    ``[W_b - W_a; U_b - U_a] x_i`` for the chunk; ``rows (m, k)``: flat neighbour indices.
    Returns ``(m, 3, C)``.
    """
    m, k = rows.shape
    g = src.index_select(0, rows.reshape(-1)).view(m, k, 3, src.shape[-1])
    g += center.unsqueeze(1)
    with torch.no_grad():
        return _leaky_mean(g, c_out, slope, eps)


def _edge_chunk_backward(
    src: Tensor, center: Tensor, rows: Tensor, grad: Tensor, c_out: int, c: float, eps: float
) -> Tensor:
    """Gradient of one chunk's output w.r.t. its per-edge ``[q | d]``: ``(m, k, 3, 2C)``.

    ``grad (m, 3, C)`` is the gradient of the chunk's output; see :class:`_DecomposedEdge`.
    """
    m, k = rows.shape
    g = src.index_select(0, rows.reshape(-1)).view(m, k, 3, src.shape[-1])
    g += center.unsqueeze(1)
    q, d = g[..., :c_out], g[..., c_out:]
    gk = (grad / k).unsqueeze(1)  # (m, 1, 3, C)
    dot = _vdot(q, d)
    den = _vdot(d, d).add_(eps)
    sc = dot.clamp(max=0.0).div_(den)  # s
    r = _vdot(gk, d).div_(den).mul_(dot < 0)  # r
    dq = torch.addcmul(gk, r.unsqueeze(2), d, value=-c)
    d.mul_((2.0 * r * sc).unsqueeze(2))
    d.addcmul_(q, r.unsqueeze(2), value=-1.0)
    d.addcmul_(gk, sc.unsqueeze(2), value=-1.0)
    d.mul_(c)
    q.copy_(dq)
    return g


# The per-chunk kernels; ``compile_kernels`` swaps in torch.compile'd versions (opt-in).
_KERNELS: dict[str, Callable[..., Tensor]] = {
    "edge": lambda *a: _edge_chunk(*a),
    "edge_backward": lambda *a: _edge_chunk_backward(*a),
}


def compile_kernels(enable: bool = True) -> None:
    """Use ``torch.compile`` for the per-edge chunk kernels (forward and backward).

    Opt-in: the first call then pays a one-off compilation (tens of seconds on a 2-core
    CPU; cached on disk by PyTorch for later processes). Worth it for long training runs.
    """
    if enable:
        _KERNELS["edge"] = torch.compile(_edge_chunk_nograd, dynamic=True)
        _KERNELS["edge_backward"] = torch.compile(_edge_chunk_backward, dynamic=True)
    else:
        _KERNELS["edge"] = lambda *a: _edge_chunk(*a)
        _KERNELS["edge_backward"] = lambda *a: _edge_chunk_backward(*a)


def _edge_chunk_nograd(
    src: Tensor, center: Tensor, rows: Tensor, c_out: int, slope: float, eps: float
) -> Tensor:
    """Out-of-place form of :func:`_edge_chunk` (what ``torch.compile`` is given)."""
    m, k = rows.shape
    g = src.index_select(0, rows.reshape(-1)).view(m, k, 3, src.shape[-1]) + center.unsqueeze(1)
    q, d = g[..., :c_out], g[..., c_out:]
    coef = _vdot(q, d).clamp(max=0.0) / (_vdot(d, d) + eps)
    return (q.sum(1) - (1.0 - slope) * (coef.unsqueeze(2) * d).sum(1)) / k


class _DecomposedEdge(torch.autograd.Function):
    """Chunked decomposed EdgeConv with a hand-written, recomputing backward.

    Forward: ``out_i = mean_j [q_ij - c s_ij d_ij]`` with ``[q | d]_ij = src_j + center_i``,
    ``s = min(<q, d>, 0) / (|d|^2 + eps)``, ``c = 1 - slope``. Only ``src``, ``center`` and
    the graph are saved; per-edge values are recomputed chunk by chunk in backward, where

    ``dq = G/k - c r d``, ``dd = -c (s G/k + r q - 2 r s d)``, ``r = [<q,d> < 0] <G/k, d> /
    (|d|^2 + eps)``.

    (Checked against autograd of the plain per-edge reference in float64.)
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: torch.autograd.function.FunctionCtx,
        src: Tensor,
        center: Tensor,
        rows: Tensor,
        c_out: int,
        slope: float,
        eps: float,
        step: int,
    ) -> Tensor:
        out = src.new_empty(src.shape[0], 3, c_out)
        for s in range(0, src.shape[0], step):
            e = min(s + step, src.shape[0])
            out[s:e] = _KERNELS["edge"](src, center[s:e], rows[s:e], c_out, slope, eps)
        ctx.save_for_backward(src, center, rows)
        ctx.consts = (c_out, slope, eps, step)
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(  # type: ignore[override]
        ctx: torch.autograd.function.FunctionCtx, grad: Tensor
    ) -> tuple[Tensor | None, ...]:
        src, center, rows = ctx.saved_tensors
        c_out, slope, eps, step = ctx.consts
        c = 1.0 - slope
        d_src = torch.zeros_like(src)
        d_center = torch.empty_like(center)
        for s in range(0, src.shape[0], step):
            e = min(s + step, src.shape[0])
            r_c = rows[s:e].reshape(-1)
            g = _KERNELS["edge_backward"](src, center[s:e], rows[s:e], grad[s:e], c_out, c, eps)
            d_center[s:e] = g.sum(1)
            d_src.index_add_(0, r_c, g.view(len(r_c), 3, -1))
        return d_src, d_center, None, None, None, None, None


def _edge_chunk_per_edge(
    flat: Tensor,
    xi: Tensor,
    center: Tensor,
    w_diff: Tensor,
    rows: Tensor,
    c_out: int,
    slope: float,
    eps: float,
) -> Tensor:
    """Per-edge EdgeConv for one input channel (``C_in = 1``), exact in float32.

    ``flat (B*N, 3, 1)`` all points, ``xi (m, 3, 1)`` the chunk's points, ``center (m, 3,
    2C)`` = ``[W_b; U_b] x_i``, ``w_diff (2C,)`` the column applied to ``x_j - x_i``.
    Returns ``(m, 3, C)``.
    """
    m, k = rows.shape
    diff = flat.index_select(0, rows.reshape(-1)).view(m, k, 3, 1) - xi.unsqueeze(1)
    return _leaky_mean(torch.addcmul(center.unsqueeze(1), diff, w_diff), c_out, slope, eps)


class EdgeConv(nn.Module):
    """VN EdgeConv: edge feature ``[x_j - x_i, x_i]`` -> VN-Linear+LeakyReLU -> mean over k.

    ``forward(feat (B, N, 3, C_in), idx (B, N, k)) -> (B, N, 3, C_out)``.
    """

    def __init__(
        self,
        c_in: int,
        c_out: int,
        slope: float = 0.2,
        eps: float = 1e-6,
        chunk_elements: int = 1 << 20,
    ) -> None:
        super().__init__()
        self.c_in = c_in
        self.layer = VNLinearLeakyReLU(2 * c_in, c_out, shared=False, slope=slope, eps=eps)
        self.chunk_elements = chunk_elements

    def forward(self, feat: Tensor, idx: Tensor) -> Tensor:
        """``feat (B, N, 3, C_in)``, ``idx (B, N, k)`` -> ``(B, N, 3, C_out)``."""
        B, N, _, C = feat.shape
        k = idx.shape[-1]
        rows = (idx + N * torch.arange(B, device=idx.device).view(B, 1, 1)).reshape(B * N, k)
        flat = feat.reshape(B * N, 3, C)
        Wab = self.layer.stacked()  # (2C', 2C): columns [a | b]
        Wa, Wb = Wab[:, :C], Wab[:, C:]
        c_out, slope, eps = self.layer.c_out, self.layer.slope, self.layer.eps
        per_edge = C == 1
        if per_edge:
            center = flat @ Wb.t()
        else:
            src = flat @ Wa.t()  # (BN, 3, 2C')
            center = flat @ (Wb - Wa).t()  # (BN, 3, 2C')
        step = max(1, self.chunk_elements // (k * 3 * Wab.shape[0]))
        grad = torch.is_grad_enabled() and center.requires_grad
        if not per_edge:
            if grad:
                out = _DecomposedEdge.apply(src, center, rows, c_out, slope, eps, step)
            else:
                out = src.new_empty(B * N, 3, c_out)
                for s in range(0, B * N, step):
                    e = min(s + step, B * N)
                    out[s:e] = _KERNELS["edge"](src, center[s:e], rows[s:e], c_out, slope, eps)
            return out.view(B, N, 3, c_out)
        outs = []
        for s in range(0, B * N, step):
            e = min(s + step, B * N)
            args = (flat, flat[s:e], center[s:e], Wa[:, 0], rows[s:e], c_out, slope, eps)
            if grad:  # cheap block (one input channel): checkpointed autograd
                outs.append(checkpoint(_edge_chunk_per_edge, *args, use_reentrant=False))
            else:
                outs.append(_edge_chunk_per_edge(*args))
        return torch.cat(outs, 0).view(B, N, 3, c_out)


class VNDGCNNEncoder(nn.Module):
    """VN-DGCNN point encoder (classification backbone up to the invariant layer, no BN).

    Five EdgeConv blocks (widths ``widths``, dynamic kNN with ``k`` neighbours recomputed in
    feature space at each block), the concatenation of their outputs, a VN-Linear+LeakyReLU
    with a shared direction to ``out_channels``, and mean pooling over points.

    ``forward(points (B, N, 3)) -> z (B, 3, out_channels)``.
    """

    def __init__(
        self,
        widths: Sequence[int] = (21, 21, 42, 85, 170),
        out_channels: int = 341,
        k: int = 40,
        slope: float = 0.2,
        eps: float = 1e-6,
        chunk_elements: int = 1 << 20,
    ) -> None:
        super().__init__()
        self.k = k
        self.out_channels = out_channels
        c_in = 1
        blocks = []
        for w in widths:
            blocks.append(EdgeConv(c_in, w, slope, eps, chunk_elements))
            c_in = w
        self.blocks = nn.ModuleList(blocks)
        self.final = VNLinearLeakyReLU(sum(widths), out_channels, True, slope, eps)

    def forward(
        self, points: Tensor, graphs: Sequence[Tensor] | None = None
    ) -> tuple[Tensor, list[Tensor]]:
        """Encode ``points (B, N, 3)`` (already centred and scaled).

        ``graphs``: optional kNN indices ``(B, N, k)`` for each block, to reuse the graph of
        another (e.g. rotated) copy of the cloud. Returns ``z (B, 3, C)`` and the graphs used.
        """
        B, N, _ = points.shape
        feat = points.unsqueeze(-1)  # (B, N, 3, 1)
        outs: list[Tensor] = []
        used: list[Tensor] = []
        for i, block in enumerate(self.blocks):
            if graphs is not None:
                idx = graphs[i]
            else:
                with torch.no_grad():
                    idx = knn(feat.detach().reshape(B, N, -1), self.k)
            used.append(idx)
            feat = block(feat, idx)
            outs.append(feat)
        feat = self.final(torch.cat(outs, -1))
        return feat.mean(1), used


@dataclass
class FieldCondition:
    """The ``z``-dependent parts of the velocity field, computed once per cloud.

    ``first (B, 3, 2 H1)``: the z part of the first layer's stacked pre-activation;
    ``lift (B, 3, 1)``: the z part of the lifting layer's equivariant vector;
    ``moment (B, 3, 3)``: the cloud's second-moment matrix when the field has moment
    channels (``None``, or zeros, for the null condition).
    """

    first: Tensor
    lift: Tensor
    moment: Tensor | None = None

    def index(self, rows: Tensor) -> FieldCondition:
        """Per-row condition for a flat batch of grasps: ``rows (M,)`` cloud indices."""
        moment = None if self.moment is None else self.moment.index_select(0, rows)
        return FieldCondition(
            self.first.index_select(0, rows), self.lift.index_select(0, rows), moment
        )


class VelocityField(nn.Module):
    """VN-MLP velocity field ``u(t, z, T) = (w, v)`` with the equivariant lifting layer.

    Input channels ``[z (C_z); R_1, R_2, R_3, x (4); t f_lift (1)]``; hidden
    VN-Linear+LeakyReLU layers ``hidden``; output VN-Linear to two vectors: the spatial
    angular velocity ``w`` and the linear velocity ``v``.

    ``moments=True`` (not in the paper) adds four input channels ``M R_1, M R_2, M R_3, M x``
    to the first layer and to the lifting layer, with ``M = (1/N) sum_i p_i p_i^T`` the
    second-moment matrix of the centred, scaled cloud. ``M -> Q M Q^T`` under a rotation
    ``Q``, so ``M T -> Q M T``: exactly equivariant. Why: the VN encoder is odd in the
    centred cloud (``z(-P) = -z(P)``), and any pooled SO(3)-equivariant vector of an object
    with a two-fold symmetry axis orthogonal to another axis vanishes, so for near-symmetric
    objects (pencils) ``z`` is tiny and dominated by point-sampling noise, while ``M`` is
    even and stable and carries the object's axes. Their weights start at zero, so a
    moment field initialised from a paper model computes the paper model's function.
    """

    def __init__(
        self,
        z_channels: int = 341,
        hidden: Sequence[int] = (256, 256, 128, 128, 128),
        slope: float = 0.2,
        eps: float = 1e-6,
        moments: bool = False,
    ) -> None:
        super().__init__()
        self.z_channels = z_channels
        self.lift = VNLinear(z_channels + 4, 1)
        c_in = z_channels + 5
        layers = []
        for h in hidden:
            layers.append(VNLinearLeakyReLU(c_in, h, False, slope, eps))
            c_in = h
        self.layers = nn.ModuleList(layers)
        self.out = VNLinear(c_in, 2)
        self.moments = bool(moments)
        if self.moments:
            width = self.layers[0].stacked().shape[0]
            # (2 H1 + 1, 4): rows of the first layer's [W; U] and, last, the lifting layer's
            self.moment_weight = nn.Parameter(torch.zeros(width + 1, 4))

    def condition(
        self, z: Tensor | None, batch: int = 1, moment: Tensor | None = None
    ) -> FieldCondition:
        """Precompute the z parts for ``z (B, 3, C_z)``; ``None`` is the null condition.

        ``moment (B, 3, 3)``: the clouds' second-moment matrices, required when the field
        has moment channels (zeros for null-condition rows), ignored otherwise.
        """
        Cz = self.z_channels
        first = self.layers[0].stacked()
        if z is None:
            ref = first
            return FieldCondition(
                ref.new_zeros(batch, 3, first.shape[0]), ref.new_zeros(batch, 3, 1)
            )
        if not self.moments:
            moment = None
        elif moment is None or tuple(moment.shape) != (z.shape[0], 3, 3):
            got = None if moment is None else tuple(moment.shape)
            raise ValueError(
                f"this field has moment channels: condition() needs moment of shape "
                f"({z.shape[0]}, 3, 3), got {got}"
            )
        return FieldCondition(z @ first[:, :Cz].t(), z @ self.lift.weight[:, :Cz].t(), moment)

    def moment_part(self, pose: Tensor, moment: Tensor) -> tuple[Tensor, Tensor]:
        """Moment-channel pre-activations of ``pose (..., 3, 4)`` for ``moment`` broadcastable
        to ``(..., 3, 3)``: the first layer's ``(..., 3, 2 H1)`` and the lift's ``(..., 3, 1)``.
        """
        mh = (moment @ pose) @ self.moment_weight.t()
        return mh[..., :-1], mh[..., -1:]

    def matrices(self) -> list[Tensor]:
        """Transposed stacked weights ``[W; U]^T`` of every layer, the output map last.

        Computing them once per :meth:`sample` call (instead of once per field evaluation)
        removes the concatenations from the ODE loop.
        """
        mats = [layer.stacked().t() for layer in self.layers]
        return [*mats, self.out.weight.t()]

    def pose_part(self, pose: Tensor, mats: list[Tensor] | None = None) -> tuple[Tensor, Tensor]:
        """Pose-dependent pre-activations: ``pose (..., 3, 4)`` (columns R_1, R_2, R_3, x).

        Returns the first layer's ``(..., 3, 2 H1)`` and the lifting layer's ``(..., 3, 1)``.
        """
        Cz = self.z_channels
        first = self.layers[0].stacked().t() if mats is None else mats[0]
        return pose @ first[Cz : Cz + 4], pose @ self.lift.weight[:, Cz:].t()

    def finish(
        self, h0: Tensor, lift: Tensor, t: Tensor, mats: list[Tensor] | None = None
    ) -> tuple[Tensor, Tensor]:
        """From first-layer pre-activations to velocities.

        ``h0 (..., 3, 2 H1)`` without the time channel, ``lift (..., 3, 1)`` the lifting
        layer's vector before multiplying by time, ``t`` broadcastable to ``(...)``.
        ``mats``: optional result of :meth:`matrices`. Returns ``w (..., 3)``, ``v (..., 3)``.
        """
        if mats is None:
            mats = self.matrices()
        lifted = t.unsqueeze(-1).unsqueeze(-1) * lift  # (..., 3, 1)
        h = self.layers[0].activate(torch.addcmul(h0, lifted, mats[0][self.z_channels + 4]))
        for layer, mat in zip(self.layers[1:], mats[1:-1], strict=True):
            h = layer.activate(h @ mat)
        out = h @ mats[-1]
        return out[..., 0], out[..., 1]

    def forward(self, t: Tensor, pose: Tensor, cond: FieldCondition) -> tuple[Tensor, Tensor]:
        """``u(t, z, T)``: ``t (...)``, ``pose (..., 3, 4)``, ``cond`` broadcastable to the
        pose's leading dims (``(B, 1, 3, .)`` for ``(B, n, 3, 4)`` poses, or per-row).

        Returns ``w (..., 3)`` and ``v (..., 3)``.
        """
        hp, lp = self.pose_part(pose)
        first, lift, moment = cond.first, cond.lift, cond.moment
        while first.dim() < hp.dim():
            first, lift = first.unsqueeze(-3), lift.unsqueeze(-3)
            moment = None if moment is None else moment.unsqueeze(-3)
        if moment is not None:  # condition() keeps it only for a moment-channel field
            mh, ml = self.moment_part(pose, moment)
            hp, lp = hp + mh, lp + ml
        return self.finish(hp + first, lp + lift, t)
