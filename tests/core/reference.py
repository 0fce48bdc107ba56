"""A plain, obviously-correct reference of the encoder, the field and the sampler.

Written from the definitions with no fast paths: kNN by broadcasting,
per-edge features ``[x_j - x_i, x_i]`` fed to a VN-Linear on ``2C`` channels, the full
346-channel field input rebuilt at every call, separate guidance passes. It uses the
parameters of a live :class:`equigrasp.EquiGraspFlow` so the two can be compared.
"""

from __future__ import annotations

import torch
from torch import Tensor

from equigrasp.core.flow import guided, integrate
from equigrasp.core.lie import from_homogeneous, to_homogeneous
from equigrasp.core.model import EquiGraspFlow
from equigrasp.core.vn import VNLinearLeakyReLU


def leaky(layer: VNLinearLeakyReLU, V: Tensor) -> Tensor:
    """VN-Linear + VN-LeakyReLU with the textbook formula, on ``V (..., 3, C)``."""
    q = V @ layer.weight.t()
    d = V @ layer.direction.t()
    dot = (q * d).sum(-2, keepdim=True)
    dd = (d * d).sum(-2, keepdim=True)
    projected = q - dot / (dd + layer.eps) * d
    keep = torch.where(dot >= 0, q, projected)
    return layer.slope * q + (1 - layer.slope) * keep


def knn_broadcast(feat: Tensor, k: int) -> Tensor:
    """``(B, N, D) -> (B, N, k)`` nearest neighbours by an explicit ``N x N x D`` broadcast."""
    dist = ((feat.unsqueeze(2) - feat.unsqueeze(1)) ** 2).sum(-1)
    return dist.topk(k, dim=-1, largest=False).indices


def edgeconv(layer: VNLinearLeakyReLU, feat: Tensor, idx: Tensor) -> Tensor:
    """Per-edge EdgeConv: ``feat (B, N, 3, C)``, ``idx (B, N, k)`` -> ``(B, N, 3, C')``."""
    B = feat.shape[0]
    nb = feat[torch.arange(B).view(B, 1, 1), idx]  # (B, N, k, 3, C)
    center = feat.unsqueeze(2).expand_as(nb)
    edge = torch.cat((nb - center, center), dim=-1)
    return leaky(layer, edge).mean(2)


def encode(model: EquiGraspFlow, scaled: Tensor, graphs: list[Tensor] | None = None) -> Tensor:
    """Reference encoder on a centred, scaled cloud ``(B, N, 3)`` -> ``z (B, 3, C)``."""
    B, N, _ = scaled.shape
    feat = scaled.unsqueeze(-1)
    outs = []
    for i, block in enumerate(model.encoder.blocks):
        idx = (
            graphs[i]
            if graphs is not None
            else knn_broadcast(feat.reshape(B, N, -1), model.config.k)
        )
        feat = edgeconv(block.layer, feat, idx)
        outs.append(feat)
    return leaky(model.encoder.final, torch.cat(outs, -1)).mean(1)


def field(
    model: EquiGraspFlow, t: Tensor, R: Tensor, x: Tensor, z: Tensor
) -> tuple[Tensor, Tensor]:
    """Reference velocity: ``t (...)``, ``R (..., 3, 3)``, ``x (..., 3)``, ``z (3, C)`` or
    broadcastable ``(..., 3, C)`` -> ``(w, v)`` each ``(..., 3)``."""
    f = model.field
    zb = z.expand(*R.shape[:-2], *z.shape[-2:])
    V = torch.cat((zb, R, x.unsqueeze(-1)), -1)  # (..., 3, C + 4)
    lifted = t.unsqueeze(-1).unsqueeze(-1) * (V @ f.lift.weight.t())
    h = torch.cat((V, lifted), -1)  # (..., 3, C + 5)
    for layer in f.layers:
        h = leaky(layer, h)
    out = h @ f.out.weight.t()
    return out[..., 0], out[..., 1]


def sample(
    model: EquiGraspFlow,
    points: Tensor,
    initial: Tensor,
    steps: int = 20,
    guidance: float = 2.0,
    solver: str = "rkmk4",
) -> Tensor:
    """Reference sampler for one cloud ``(N, 3)`` from given prior poses ``(n, 4, 4)``."""
    s = model.config.position_scale
    mu = points.mean(0)
    z = encode(model, ((points - mu) * s).unsqueeze(0))[0]
    zero = torch.zeros_like(z)

    def cond(t: float, R: Tensor, x: Tensor) -> tuple[Tensor, Tensor]:
        return field(model, torch.full(R.shape[:-2], t, dtype=R.dtype), R, x, z)

    def uncond(t: float, R: Tensor, x: Tensor) -> tuple[Tensor, Tensor]:
        return field(model, torch.full(R.shape[:-2], t, dtype=R.dtype), R, x, zero)

    R0, x0 = from_homogeneous(initial)
    R, x = integrate(guided(cond, uncond, guidance), R0, (x0 - mu) * s, steps, solver)
    return to_homogeneous(R, x / s + mu)
