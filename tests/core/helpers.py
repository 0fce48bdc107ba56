"""Small shared helpers for the core tests: clouds, rigid motions, models."""

from __future__ import annotations

import torch

from equigrasp.core.lie import random_rotations, to_homogeneous
from equigrasp.core.model import EquiGraspFlow, EquiGraspFlowConfig

SMALL = EquiGraspFlowConfig(
    encoder_widths=(5, 5, 6, 7, 8), z_channels=9, k=8, field_hidden=(12, 12, 10)
)


def cloud(
    n: int, seed: int, batch: int | None = None, dtype: torch.dtype = torch.float64
) -> torch.Tensor:
    """An anisotropic ~10 cm cloud in metres, off the origin: ``(n, 3)`` or ``(B, n, 3)``."""
    g = torch.Generator().manual_seed(seed)
    shape = (n, 3) if batch is None else (batch, n, 3)
    p = torch.randn(*shape, dtype=dtype, generator=g) * torch.tensor(
        [0.05, 0.03, 0.015], dtype=dtype
    )
    return p + torch.tensor([0.3, -0.2, 0.5], dtype=dtype)


def rigid(seed: int, dtype: torch.dtype = torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    """A random rigid motion ``(R (3, 3), x (3,))`` with a translation of ~1 m."""
    g = torch.Generator().manual_seed(seed)
    return random_rotations(dtype=dtype, generator=g), torch.randn(3, dtype=dtype, generator=g)


def transform_points(R: torch.Tensor, x: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """``R p + x`` for points ``(..., 3)``."""
    return p @ R.T + x


def transform_poses(R: torch.Tensor, x: torch.Tensor, T: torch.Tensor) -> torch.Tensor:
    """``T' T`` for poses ``(..., 4, 4)``."""
    return to_homogeneous(R, x) @ T


def model(
    config: EquiGraspFlowConfig | None = None, seed: int = 0, dtype: torch.dtype = torch.float64
) -> EquiGraspFlow:
    """A randomly initialised model (paper architecture by default).

    The output layer is scaled up so that the untrained flow moves poses by O(1) (scaled
    units) and the tests see a non-trivial transport, not the near-zero field of the init.
    """
    torch.manual_seed(seed)
    m = EquiGraspFlow(config).to(dtype)
    with torch.no_grad():
        m.field.out.weight.mul_(1.0 / m.field.out.weight.abs().max())
        probe = cloud(m.config.k + 40, seed + 1, dtype=dtype)
        R = torch.eye(3, dtype=dtype).expand(1, 8, 3, 3)
        x = torch.zeros(1, 8, 3, dtype=dtype)
        scaled = (probe - probe.mean(0))[None] * m.config.position_scale
        z = m.encoder(scaled)[0]
        pose = torch.cat((R, x.unsqueeze(-1)), -1)
        cond = m.field.condition(z, moment=m.moments(scaled))
        w, v = m.field(torch.full((1, 8), 0.5, dtype=dtype), pose, cond)
        m.field.out.weight.mul_(1.0 / float(torch.cat((w, v)).abs().max()))
    return m
