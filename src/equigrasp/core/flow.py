"""Flows on SO(3) x R^3: prior, geodesic probability path, flow-matching targets, solvers.

State: a batch of poses ``(R (..., 3, 3), x (..., 3))``. A velocity field is any callable
``field(t: float, R, x) -> (w (..., 3), v (..., 3))`` where ``w`` is the *spatial* angular
velocity (``dR/dt = [w] R``) and ``v = dx/dt``. The spatial form is the natural equivariant
choice: under a global rotation ``R'`` both ``w`` and ``v`` become ``R' w`` and ``R' v``.

Solvers
-------
* ``euler``: Lie-Euler, ``R <- exp(h [w]) R`` (equivalently ``R exp(h [R^T w])``),
  ``x <- x + h v``. First order.
* ``rkmk4``: Runge-Kutta-Munthe-Kaas of order 4 with the classical RK4 tableau, applied to
  the exponential coordinates ``theta`` of ``R(t) = exp([theta]) R_n``:
  ``theta' = dexp^{-1}_theta(w)``, with ``dexp^{-1}`` truncated after the double
  commutator, ``v - [theta, v]/2 + [theta, [theta, v]]/12`` (``[a, b] = a x b`` in so(3)).
  Translation uses classical RK4 on the same stages. Fourth order (checked in tests).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from equigrasp.core.lie import randn, random_rotations, so3_exp, so3_log

__all__ = [
    "Field",
    "flow_matching_targets",
    "geodesic_path",
    "guided",
    "integrate",
    "sample_prior",
]

Field = Callable[[float, Tensor, Tensor], tuple[Tensor, Tensor]]
SOLVERS = ("euler", "rkmk4")


def sample_prior(
    shape: tuple[int, ...],
    dtype: torch.dtype = torch.float32,
    device: torch.device | str | None = None,
    generator: torch.Generator | None = None,
    mean: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Draw ``shape`` poses from uniform(SO(3)) x Normal(mean, I).

    ``mean`` broadcasts to ``(*shape, 3)`` (default 0: the cloud centroid in centred
    coordinates). Returns ``R (*shape, 3, 3)`` and ``x (*shape, 3)``.
    """
    R = random_rotations(*shape, dtype=dtype, device=device, generator=generator)
    x = randn(*shape, 3, dtype=dtype, device=device, generator=generator)
    if mean is not None:
        x = x + mean
    return R, x


def geodesic_path(
    R0: Tensor, x0: Tensor, R1: Tensor, x1: Tensor, t: Tensor
) -> tuple[Tensor, Tensor]:
    """Point at time ``t (...)`` on the geodesic from ``(R0, x0)`` to ``(R1, x1)``.

    ``R_t = R0 exp(t log(R0^T R1))``, ``x_t = (1 - t) x0 + t x1``; shapes ``(..., 3, 3)``
    and ``(..., 3)``.
    """
    omega = so3_log(R0.transpose(-1, -2) @ R1)
    tt = t.unsqueeze(-1)
    return R0 @ so3_exp(tt * omega), (1.0 - tt) * x0 + tt * x1


def flow_matching_targets(R0: Tensor, x0: Tensor, R1: Tensor, x1: Tensor) -> tuple[Tensor, Tensor]:
    """Target velocities of the geodesic path, constant in time (no ``1/(1-t)`` blow-up).

    Spatial angular velocity ``w* = R0 log(R0^T R1)`` (equal to ``R_t`` times the body
    velocity ``log(R0^T R1)`` for every ``t``) and ``v* = x1 - x0``; shapes ``(..., 3)``.
    """
    omega = so3_log(R0.transpose(-1, -2) @ R1)
    return (R0 @ omega.unsqueeze(-1)).squeeze(-1), x1 - x0


def guided(cond: Field, uncond: Field, beta: float) -> Field:
    """Classifier-free guidance ``(1 - beta) u(null) + beta u(P)`` of two fields.

    (The model evaluates both branches in one batched pass; this is the plain form.)
    """

    def field(t: float, R: Tensor, x: Tensor) -> tuple[Tensor, Tensor]:
        wc, vc = cond(t, R, x)
        wu, vu = uncond(t, R, x)
        return (1 - beta) * wu + beta * wc, (1 - beta) * vu + beta * vc

    return field


def _dexpinv(theta: Tensor, v: Tensor) -> Tensor:
    """Truncated ``dexp^{-1}_theta(v) = v - [theta, v]/2 + [theta, [theta, v]]/12``."""
    tv = torch.linalg.cross(theta, v, dim=-1)
    return v - 0.5 * tv + torch.linalg.cross(theta, tv, dim=-1) / 12.0


def _lie_euler_step(
    field: Field, t: float, h: float, R: Tensor, x: Tensor
) -> tuple[Tensor, Tensor]:
    w, v = field(t, R, x)
    return so3_exp(h * w) @ R, x + h * v


def _rkmk4_step(field: Field, t: float, h: float, R: Tensor, x: Tensor) -> tuple[Tensor, Tensor]:
    w1, v1 = field(t, R, x)
    k1 = h * w1
    th = 0.5 * k1
    w2, v2 = field(t + 0.5 * h, so3_exp(th) @ R, x + 0.5 * h * v1)
    k2 = h * _dexpinv(th, w2)
    th = 0.5 * k2
    w3, v3 = field(t + 0.5 * h, so3_exp(th) @ R, x + 0.5 * h * v2)
    k3 = h * _dexpinv(th, w3)
    w4, v4 = field(t + h, so3_exp(k3) @ R, x + h * v3)
    k4 = h * _dexpinv(k3, w4)
    theta = (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
    x_new = x + (h / 6.0) * (v1 + 2.0 * v2 + 2.0 * v3 + v4)
    return so3_exp(theta) @ R, x_new


def integrate(
    field: Field,
    R0: Tensor,
    x0: Tensor,
    steps: int = 20,
    solver: str = "rkmk4",
    t0: float = 0.0,
    t1: float = 1.0,
) -> tuple[Tensor, Tensor]:
    """Integrate ``dR/dt = [w] R, dx/dt = v`` from ``t0`` to ``t1`` with uniform steps.

    ``R0 (..., 3, 3)``, ``x0 (..., 3)``; returns the final ``(R, x)`` of the same shapes.
    """
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}; expected one of {SOLVERS}")
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    step = _rkmk4_step if solver == "rkmk4" else _lie_euler_step
    h = (t1 - t0) / steps
    R, x = R0, x0
    for i in range(steps):
        R, x = step(field, t0 + i * h, h, R, x)
    return R, x
