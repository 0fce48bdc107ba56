"""PointNet++ set abstraction in plain PyTorch (the backbone of the 6-DOF GraspNet baseline).

Everything runs on any device without compiled extensions:

- :func:`farthest_point_sample`: greedy farthest-point sampling, vectorised over the batch,
  deterministic from a start index (ties go to the lowest index);
- :func:`ball_query`: for every centre, the first ``nsample`` point indices (in index order)
  strictly within ``radius``, padded with the first one found, as PointNet++'s kernel does;
- :class:`SetAbstraction`: sample + group + shared MLP (linear, BatchNorm, ReLU) + max-pool,
  with the centre-relative xyz concatenated in front of the grouped features, or the
  group-all variant (absolute xyz in front, one group);
- :class:`PointNet2Backbone`: SA(128, 0.02, 64) -> SA(32, 0.04, 128) -> group-all SA ->
  two FC layers with BatchNorm and ReLU.

Batching of (cloud, sample) pairs. GraspNet runs one backbone pass per (cloud, grasp) pair
but many pairs share a cloud. :class:`PointNet2Backbone` therefore takes the clouds
``xyz (B, N, 3)``, a per-sample feature ``extra (P, E)`` broadcast to every point, and
``rows (P,)`` naming each sample's cloud: sampling and grouping are computed once per cloud.
The first layer of each shared MLP is linear, so it is applied to the points before they
are grouped (the grouped result is a gather of it plus the centre-relative xyz term): this
is the same function as the concatenate-then-multiply layer of PointNet++ with the same
weights (``weight[:, :3]`` multiplies the relative xyz, the rest the point features), at a
fraction of the cost.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
from torch import Tensor, nn

__all__ = [
    "PointNet2Backbone",
    "SetAbstraction",
    "ball_query",
    "farthest_point_sample",
    "gather_points",
    "square_distance",
]


def square_distance(a: Tensor, b: Tensor) -> Tensor:
    """Squared distances ``(B, S, N)`` between ``a (B, S, 3)`` and ``b (B, N, 3)``.

    Computed as ``dx*dx + dy*dy + dz*dz`` of the differences (not the expanded dot-product
    form), so equal inputs give bit-identical results on every path.
    """
    d = a.unsqueeze(2) - b.unsqueeze(1)
    return d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]


def gather_points(x: Tensor, idx: Tensor) -> Tensor:
    """``x (B, N, C)`` rows at ``idx (B, ...)`` -> ``(B, ..., C)``."""
    B = x.shape[0]
    flat = idx.reshape(B, -1)
    out = torch.gather(x, 1, flat.unsqueeze(-1).expand(-1, -1, x.shape[-1]))
    return out.reshape(*idx.shape, x.shape[-1])


def farthest_point_sample(xyz: Tensor, npoint: int, start: int | Tensor = 0) -> Tensor:
    """Greedy farthest-point sampling of ``npoint`` indices from ``xyz (B, N, 3)``.

    The first index is ``start`` (an int or a ``(B,)`` tensor); each next one is the point
    whose squared distance to the chosen set is largest (lowest index on ties).

    Returns:
        ``(B, npoint)`` int64 indices.
    """
    if xyz.dim() != 3 or xyz.shape[-1] != 3:
        raise ValueError(f"xyz must have shape (B, N, 3), got {tuple(xyz.shape)}")
    B, N, _ = xyz.shape
    if not 1 <= npoint <= N:
        raise ValueError(f"npoint must be in [1, {N}] (the points per cloud), got {npoint}")
    device = xyz.device
    if isinstance(start, Tensor):
        cur = start.to(device=device, dtype=torch.long).reshape(B)
    else:
        cur = torch.full((B,), int(start), dtype=torch.long, device=device)
    if bool(((cur < 0) | (cur >= N)).any()):
        raise ValueError(f"start must be in [0, {N}), got {cur.tolist()}")
    out = torch.empty(B, npoint, dtype=torch.long, device=device)
    dist = torch.full((B, N), float("inf"), dtype=xyz.dtype, device=device)
    batch = torch.arange(B, device=device)
    for i in range(npoint):
        out[:, i] = cur
        c = xyz[batch, cur].unsqueeze(1)  # (B, 1, 3)
        dist = torch.minimum(dist, square_distance(c, xyz)[:, 0])
        cur = torch.argmax(dist, dim=1)  # first maximum on ties
    return out


def ball_query(xyz: Tensor, centres: Tensor, radius: float, nsample: int) -> Tensor:
    """Neighbour indices ``(B, S, nsample)`` of ``centres (B, S, 3)`` in ``xyz (B, N, 3)``.

    For each centre: the indices of the points with squared distance ``< radius**2``, in
    increasing index order, the first ``nsample`` of them; fewer are padded with the first
    one found, and a centre with none gets index 0 (PointNet++'s ball-query kernel).
    """
    if xyz.dim() != 3 or centres.dim() != 3 or xyz.shape[-1] != 3 or centres.shape[-1] != 3:
        raise ValueError(
            f"xyz and centres must be (B, N, 3) and (B, S, 3), got {tuple(xyz.shape)} and "
            f"{tuple(centres.shape)}"
        )
    if nsample < 1:
        raise ValueError(f"nsample must be >= 1, got {nsample}")
    N = xyz.shape[1]
    inside = square_distance(centres, xyz) < radius * radius  # (B, S, N)
    arange = torch.arange(N, device=xyz.device)
    key = torch.where(inside, arange, N)  # in-ball points keep their index, others sort last
    k = min(nsample, N)
    first = torch.topk(key, k, dim=-1, largest=False, sorted=True).values
    if k < nsample:
        first = torch.cat((first, first.new_full((*first.shape[:-1], nsample - k), N)), -1)
    pad = first[..., :1]
    pad = torch.where(pad == N, torch.zeros_like(pad), pad)
    return torch.where(first == N, pad, first)


def _max_pool(x: Tensor, dim: int, keepdim: bool = False) -> Tensor:
    """Max of ``x`` over ``dim`` (PointNet++'s pooling).

    ``torch.max`` with indices, not ``amax``: the same values, and a backward that scatters
    into the arg-max instead of comparing the whole input with the maximum (4x cheaper on
    the grouped features). On ties the gradient goes to one element instead of being
    shared, which changes nothing here: tied entries are copies of the same gathered point
    (ball-query padding) or ReLU zeros, whose gradient is zero either way.
    """
    return x.max(dim=dim, keepdim=keepdim).values


def _add_rows(per_cloud: Tensor, rows: Tensor, per_sample: Tensor) -> Tensor:
    """``per_cloud[rows] + per_sample`` (broadcast), without the copy for one cloud."""
    if per_cloud.shape[0] == 1:
        return per_sample + per_cloud
    return per_cloud[rows].add_(per_sample)


class SharedMLP(nn.Module):
    """Per-point layers ``Linear (no bias) -> BatchNorm -> ReLU`` over the last dimension.

    PointNet++'s 1x1 convolutions with BatchNorm, written channel-last. The first layer's
    matrix is :attr:`first` (``(widths[0], in_channels)``); :meth:`rest` applies the
    BatchNorm/ReLU of the first layer and the remaining layers.
    """

    def __init__(self, in_channels: int, widths: Sequence[int]) -> None:
        super().__init__()
        dims = [int(in_channels), *(int(w) for w in widths)]
        self.linears = nn.ModuleList(
            nn.Linear(a, b, bias=False) for a, b in itertools.pairwise(dims)
        )
        self.norms = nn.ModuleList(nn.BatchNorm1d(b) for b in dims[1:])

    @property
    def first(self) -> Tensor:
        """Weight of the first layer, ``(C_1, C_in)``."""
        return self.linears[0].weight

    def _affine(self, i: int) -> tuple[Tensor, Tensor]:
        """Eval-mode BatchNorm ``i`` as ``x * scale + shift`` (running statistics)."""
        bn = self.norms[i]
        scale = bn.weight * torch.rsqrt(bn.running_var + bn.eps)
        return scale, bn.bias - bn.running_mean * scale

    def rest(self, pre: Tensor) -> Tensor:
        """``pre (..., C_1)``: the first layer's pre-activation -> ``(..., C_last)``.

        In eval mode each BatchNorm is folded into its layer (one GEMM + ReLU per layer).
        """
        if self.training or not self.norms[0].track_running_stats:
            shape = pre.shape
            x = torch.relu_(self.norms[0](pre.reshape(-1, shape[-1]))).reshape(shape)
            for lin, bn in zip(self.linears[1:], self.norms[1:], strict=True):
                y = lin(x)
                x = torch.relu_(bn(y.reshape(-1, y.shape[-1]))).reshape(y.shape)
            return x
        scale, shift = self._affine(0)
        x = torch.relu_(torch.addcmul(shift, pre, scale))
        for i in range(1, len(self.linears)):
            scale, shift = self._affine(i)
            W = self.linears[i].weight * scale.unsqueeze(1)
            x = torch.relu_(torch.nn.functional.linear(x, W, shift))
        return x

    def forward(self, x: Tensor) -> Tensor:
        """``(..., C_in)`` -> ``(..., C_last)``."""
        return self.rest(self.linears[0](x))


class SetAbstraction(nn.Module):
    """One PointNet++ set-abstraction level (see the module docstring for the batching).

    Args:
        in_channels: point feature channels (the relative or absolute xyz is added to these).
        widths: shared-MLP widths.
        npoint, radius, nsample: FPS centres, ball radius (m) and neighbours; all ``None``
            for the group-all level.
    """

    def __init__(
        self,
        in_channels: int,
        widths: Sequence[int],
        npoint: int | None = None,
        radius: float | None = None,
        nsample: int | None = None,
    ) -> None:
        super().__init__()
        given = [v is not None for v in (npoint, radius, nsample)]
        if any(given) and not all(given):
            raise ValueError("npoint, radius and nsample must all be given, or none (group all)")
        self.npoint, self.radius, self.nsample = npoint, radius, nsample
        self.group_all = npoint is None
        self.in_channels = int(in_channels)
        self.mlp = SharedMLP(3 + self.in_channels, widths)

    @property
    def out_channels(self) -> int:
        """Feature channels of the output."""
        return self.mlp.linears[-1].out_features

    def geometry(self, xyz: Tensor) -> tuple[Tensor, Tensor] | None:
        """Centres ``(B, S, 3)`` and neighbour indices ``(B, S, K)`` of ``xyz (B, N, 3)``
        (``None`` for the group-all level)."""
        if self.group_all:
            return None
        assert self.npoint is not None and self.radius is not None and self.nsample is not None
        centre_idx = farthest_point_sample(xyz, self.npoint)
        centres = gather_points(xyz, centre_idx)
        return centres, ball_query(xyz, centres, self.radius, self.nsample)

    def forward(
        self,
        xyz: Tensor,
        point_pre: Tensor,
        rows: Tensor,
        geometry: tuple[Tensor, Tensor] | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Abstract per-sample features.

        Args:
            xyz: ``(B, N, 3)`` points of the clouds.
            point_pre: ``(P, N, C_1)`` the first layer's feature part at every point of each
                sample: ``features @ self.mlp.first[:, 3:].T``.
            rows: ``(P,)`` cloud of each sample.
            geometry: from :meth:`geometry` (computed here when ``None``).

        Returns:
            New centres ``(B, S, 3)`` (``(B, 1, 3)`` zeros for group-all) and features
            ``(P, S, C_out)``.
        """
        W_xyz = self.mlp.first[:, :3]
        if self.group_all:
            pre = (xyz @ W_xyz.T)[rows] + point_pre  # absolute xyz in front, one group
            feat = _max_pool(self.mlp.rest(pre), 1, keepdim=True)
            return xyz.new_zeros(xyz.shape[0], 1, 3), feat
        if geometry is None:
            geometry = self.geometry(xyz)
        assert geometry is not None
        centres, idx = geometry
        rel = gather_points(xyz, idx) - centres.unsqueeze(2)  # (B, S, K, 3)
        pre = _add_rows(rel @ W_xyz.T, rows, gather_points(point_pre, idx[rows]))
        return centres, _max_pool(self.mlp.rest(pre), 2)  # (P, S, C_out)


class PointNet2Backbone(nn.Module):
    """6-DOF GraspNet's PointNet++ (two SA levels, a group-all SA and two FC layers).

    Every point of a sample carries ``[xyz, extra]`` (``extra (P, E)``: the flattened grasp
    in the encoder, the latent code in the decoder).

    Args:
        extra_features: ``E``.
        npoint, radius, nsample: of the two sampling levels.
        sa_widths: shared-MLP widths of the three SA levels.
        fc_widths: widths of the FC layers (each Linear -> BatchNorm -> ReLU).
    """

    def __init__(
        self,
        extra_features: int,
        npoint: Sequence[int] = (128, 32),
        radius: Sequence[float] = (0.02, 0.04),
        nsample: Sequence[int] = (64, 128),
        sa_widths: Sequence[Sequence[int]] = ((64, 64, 128), (128, 128, 256), (256, 256, 512)),
        fc_widths: Sequence[int] = (1024, 1024),
    ) -> None:
        super().__init__()
        if len(sa_widths) != 3 or len(npoint) != 2 or len(radius) != 2 or len(nsample) != 2:
            raise ValueError("PointNet2Backbone needs 3 SA widths and 2 npoint/radius/nsample")
        self.extra_features = int(extra_features)
        self.sa1 = SetAbstraction(
            3 + self.extra_features, sa_widths[0], npoint[0], radius[0], nsample[0]
        )
        self.sa2 = SetAbstraction(
            self.sa1.out_channels, sa_widths[1], npoint[1], radius[1], nsample[1]
        )
        self.sa3 = SetAbstraction(self.sa2.out_channels, sa_widths[2])
        layers: list[nn.Module] = []
        dims = [self.sa3.out_channels, *(int(w) for w in fc_widths)]
        for a, b in itertools.pairwise(dims):
            layers += [nn.Linear(a, b), nn.BatchNorm1d(b), nn.ReLU(inplace=True)]
        self.fc = nn.Sequential(*layers)

    @property
    def out_channels(self) -> int:
        """Width of the output code."""
        return self.fc[-3].out_features

    def geometry(self, xyz: Tensor) -> tuple[tuple[Tensor, Tensor], tuple[Tensor, Tensor]]:
        """FPS centres and ball-query indices of both sampling levels for ``xyz (B, N, 3)``."""
        g1 = self.sa1.geometry(xyz)
        assert g1 is not None
        g2 = self.sa2.geometry(g1[0])
        assert g2 is not None
        return g1, g2

    def forward(
        self,
        xyz: Tensor,
        extra: Tensor,
        rows: Tensor,
        geometry: tuple[tuple[Tensor, Tensor], tuple[Tensor, Tensor]] | None = None,
    ) -> Tensor:
        """Codes ``(P, C)`` of the samples ``(xyz[rows], extra)``.

        Args:
            xyz: ``(B, N, 3)`` clouds (GraspNet: centred, metres).
            extra: ``(P, E)`` per-sample features broadcast to every point.
            rows: ``(P,)`` int64 cloud index of each sample.
            geometry: from :meth:`geometry` (computed here when ``None``).
        """
        if extra.shape[-1] != self.extra_features:
            raise ValueError(
                f"extra must have {self.extra_features} features, got {tuple(extra.shape)}"
            )
        if geometry is None:
            geometry = self.geometry(xyz)
        g1, g2 = geometry
        W = self.sa1.mlp.first  # columns: relative xyz (3), xyz (3), extra (E)
        per_cloud = xyz @ W[:, 3:6].T  # (B, N, C_1): the point's own xyz
        per_sample = (extra @ W[:, 6:].T).unsqueeze(1)  # (P, 1, C_1)
        c1, f1 = self._sa1(xyz, per_cloud, per_sample, rows, g1)
        c2, f2 = self.sa2(c1, f1 @ self.sa2.mlp.first[:, 3:].T, rows, g2)
        _, f3 = self.sa3(c2, f2 @ self.sa3.mlp.first[:, 3:].T, rows)
        return self.fc(f3[:, 0])

    def _sa1(
        self,
        xyz: Tensor,
        per_cloud: Tensor,
        per_sample: Tensor,
        rows: Tensor,
        geometry: tuple[Tensor, Tensor],
    ) -> tuple[Tensor, Tensor]:
        """First level: the point-xyz term is gathered per cloud, the extra term is a
        per-sample constant added after grouping."""
        sa = self.sa1
        centres, idx = geometry
        rel = gather_points(xyz, idx) - centres.unsqueeze(2)  # (B, S, K, 3)
        pre_cloud = rel @ sa.mlp.first[:, :3].T + gather_points(per_cloud, idx)  # (B, S, K, C)
        pre = _add_rows(pre_cloud, rows, per_sample.unsqueeze(1))  # (P, S, K, C)
        return centres, _max_pool(sa.mlp.rest(pre), 2)
