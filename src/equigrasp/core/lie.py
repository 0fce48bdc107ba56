"""Lie groups SO(3) and SE(3) (as a rotation plus a translation), batched over leading dims.

Conventions
-----------
* ``hat(a)`` is the skew matrix with ``[a]_12 = -a3, [a]_13 = a2, [a]_23 = -a1`` so that
  ``hat(a) @ b == cross(a, b)``; ``vee`` is its inverse.
* ``so3_exp`` / ``so3_log`` map between rotation vectors ``(..., 3)`` and rotation matrices
  ``(..., 3, 3)``. They use roma's quaternion route, which is accurate for angles from 0 to pi
  and has finite gradients at both ends (checked in ``tests/core/test_lie.py``).
* An SE(3) pose is either a pair ``(R (..., 3, 3), x (..., 3))`` or a homogeneous matrix
  ``(..., 4, 4)``; ``T' T = (R' R, R' x + x')``.
"""

from __future__ import annotations

import roma
import torch
from torch import Tensor

__all__ = [
    "compose",
    "from_homogeneous",
    "hat",
    "inverse",
    "randn",
    "random_rotations",
    "se3_distance",
    "so3_exp",
    "so3_log",
    "to_homogeneous",
    "vee",
]


def hat(a: Tensor) -> Tensor:
    """Skew-symmetric matrix of a vector: ``(..., 3) -> (..., 3, 3)``, ``hat(a) b = a x b``."""
    a1, a2, a3 = a.unbind(-1)
    zero = torch.zeros_like(a1)
    rows = (
        torch.stack((zero, -a3, a2), dim=-1),
        torch.stack((a3, zero, -a1), dim=-1),
        torch.stack((-a2, a1, zero), dim=-1),
    )
    return torch.stack(rows, dim=-2)


def vee(A: Tensor) -> Tensor:
    """Vector of a skew-symmetric matrix: ``(..., 3, 3) -> (..., 3)``.

    Uses the antisymmetric part, so it is also the projection of any matrix onto so(3).
    """
    return 0.5 * torch.stack(
        (A[..., 2, 1] - A[..., 1, 2], A[..., 0, 2] - A[..., 2, 0], A[..., 1, 0] - A[..., 0, 1]),
        dim=-1,
    )


def so3_exp(w: Tensor) -> Tensor:
    """Exponential map of SO(3): rotation vector ``(..., 3)`` -> rotation matrix ``(..., 3, 3)``."""
    return roma.rotvec_to_rotmat(w)


def so3_log(R: Tensor) -> Tensor:
    """Logarithm of SO(3): rotation matrix ``(..., 3, 3)`` -> rotation vector ``(..., 3)``.

    The result has norm in ``[0, pi]``.
    """
    return roma.rotmat_to_rotvec(R)


def compose(R1: Tensor, x1: Tensor, R2: Tensor, x2: Tensor) -> tuple[Tensor, Tensor]:
    """SE(3) product ``T1 T2 = (R1 R2, R1 x2 + x1)``; shapes ``(..., 3, 3)``, ``(..., 3)``."""
    return R1 @ R2, (R1 @ x2.unsqueeze(-1)).squeeze(-1) + x1


def inverse(R: Tensor, x: Tensor) -> tuple[Tensor, Tensor]:
    """SE(3) inverse ``T^-1 = (R^T, -R^T x)``; shapes ``(..., 3, 3)``, ``(..., 3)``."""
    Rt = R.transpose(-1, -2)
    return Rt, -(Rt @ x.unsqueeze(-1)).squeeze(-1)


def to_homogeneous(R: Tensor, x: Tensor) -> Tensor:
    """``(R (..., 3, 3), x (..., 3))`` -> homogeneous matrix ``(..., 4, 4)``."""
    T = torch.zeros(*R.shape[:-2], 4, 4, dtype=R.dtype, device=R.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = x
    T[..., 3, 3] = 1.0
    return T


def from_homogeneous(T: Tensor) -> tuple[Tensor, Tensor]:
    """Homogeneous matrix ``(..., 4, 4)`` -> ``(R (..., 3, 3), x (..., 3))``."""
    return T[..., :3, :3], T[..., :3, 3]


def se3_distance(T1: Tensor, T2: Tensor) -> Tensor:
    """Distance ``sqrt(||log(R1^T R2)||^2 + ||x1 - x2||^2)`` between poses ``(..., 4, 4)``.

    Radians and the poses' length unit (metres for the paper's metric). Broadcasts over the
    leading dims, so ``se3_distance(A[:, None], B[None])`` gives the ``(n, m)`` cost matrix.
    """
    R1, x1 = from_homogeneous(T1)
    R2, x2 = from_homogeneous(T2)
    rot = so3_log(R1.transpose(-1, -2) @ R2)
    return torch.sqrt((rot * rot).sum(-1) + ((x1 - x2) ** 2).sum(-1))


def randn(
    *shape: int,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
    generator: torch.Generator | None = None,
    uniform: bool = False,
) -> Tensor:
    """``torch.randn`` (or ``torch.rand`` with ``uniform``) drawn on ``generator``'s device."""
    fn = torch.rand if uniform else torch.randn
    if generator is None:
        return fn(*shape, dtype=dtype, device=device)
    out = fn(*shape, dtype=dtype, device=generator.device, generator=generator)
    return out.to(device) if device is not None else out


def random_rotations(
    *shape: int,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
    generator: torch.Generator | None = None,
) -> Tensor:
    """Uniform (Haar) random rotations ``(*shape, 3, 3)`` from normalised Gaussian quaternions.

    With a ``generator`` the numbers are drawn on the generator's device (so a CPU generator
    gives the same rotations for a CUDA model) and moved to ``device``.
    """
    q = randn(*shape, 4, dtype=dtype, device=device, generator=generator)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(dtype).tiny)
    return roma.unitquat_to_rotmat(q)
