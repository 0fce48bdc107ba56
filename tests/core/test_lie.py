"""SO(3)/SE(3) maps: round trips, edge angles, gradients, group laws, uniformity."""

from __future__ import annotations

import math

import pytest
import torch

from equigrasp.core.lie import (
    compose,
    from_homogeneous,
    hat,
    inverse,
    random_rotations,
    se3_distance,
    so3_exp,
    so3_log,
    to_homogeneous,
    vee,
)

ANGLES = [0.0, 1e-8, 1e-5, 0.3, 1.0, 2.5, math.pi - 1e-6]


def _axes(n: int, seed: int) -> torch.Tensor:
    a = torch.randn(n, 3, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return a / a.norm(dim=-1, keepdim=True)


def test_hat_matches_cross_and_convention() -> None:
    a, b = torch.randn(2, 10, 3, dtype=torch.float64)
    assert torch.allclose(hat(a) @ b.unsqueeze(-1), torch.linalg.cross(a, b).unsqueeze(-1))
    A = hat(torch.tensor([1.0, 2.0, 3.0]))
    assert A[0, 1] == -3.0 and A[0, 2] == 2.0 and A[1, 2] == -1.0
    assert torch.allclose(vee(hat(a)), a)


@pytest.mark.parametrize("angle", ANGLES)
def test_exp_log_round_trip(angle: float) -> None:
    w = _axes(64, 0) * angle
    R = so3_exp(w)
    eye = torch.eye(3, dtype=torch.float64)
    assert torch.allclose(R.transpose(-1, -2) @ R, eye.expand_as(R), atol=1e-14)
    assert torch.allclose(torch.linalg.det(R), torch.ones(64, dtype=torch.float64), atol=1e-14)
    assert (so3_log(R) - w).abs().max() < 1e-9
    # exp against the matrix exponential of the skew matrix
    assert (R - torch.linalg.matrix_exp(hat(w))).abs().max() < 1e-13


@pytest.mark.parametrize("angle", ANGLES)
def test_gradients_finite(angle: float) -> None:
    w = (_axes(16, 1) * angle).requires_grad_(True)
    R = so3_exp(w)
    (R * torch.randn_like(R)).sum().backward()
    assert torch.isfinite(w.grad).all()
    Rl = R.detach().requires_grad_(True)
    (so3_log(Rl) * torch.randn(16, 3, dtype=torch.float64)).sum().backward()
    assert torch.isfinite(Rl.grad).all()


def test_log_of_exp_gradient_is_identity_away_from_pi() -> None:
    w = (_axes(8, 2) * 1.3).requires_grad_(True)
    J = torch.autograd.functional.jacobian(lambda u: so3_log(so3_exp(u)), w)
    eye = torch.eye(3, dtype=torch.float64)
    for i in range(8):
        assert torch.allclose(J[i, :, i, :], eye, atol=1e-10)


def test_compose_inverse_and_homogeneous() -> None:
    g = torch.Generator().manual_seed(3)
    R1, R2 = random_rotations(2, 5, dtype=torch.float64, generator=g)
    x1, x2 = torch.randn(2, 5, 3, dtype=torch.float64, generator=g)
    R, x = compose(R1, x1, R2, x2)
    T = to_homogeneous(R1, x1) @ to_homogeneous(R2, x2)
    assert torch.allclose(to_homogeneous(R, x), T)
    Ri, xi = inverse(R1, x1)
    Re, xe = compose(R1, x1, Ri, xi)
    assert torch.allclose(Re, torch.eye(3, dtype=torch.float64).expand_as(Re))
    assert xe.abs().max() < 1e-14
    Rb, xb = from_homogeneous(T)
    assert torch.allclose(Rb, R) and torch.allclose(xb, x)


def test_se3_distance() -> None:
    g = torch.Generator().manual_seed(4)
    R = random_rotations(6, dtype=torch.float64, generator=g)
    x = torch.randn(6, 3, dtype=torch.float64, generator=g)
    T = to_homogeneous(R, x)
    assert se3_distance(T, T).abs().max() < 1e-7
    # rotation by angle a about a body axis plus a translation d: sqrt(a^2 + |d|^2)
    a, d = 0.7, torch.tensor([0.03, -0.04, 0.0], dtype=torch.float64)
    Rz = so3_exp(torch.tensor([0.0, 0.0, a], dtype=torch.float64))
    T2 = to_homogeneous(R @ Rz, x + d)
    assert torch.allclose(
        se3_distance(T, T2), torch.full((6,), math.hypot(a, 0.05), dtype=torch.float64)
    )
    D = se3_distance(T[:, None], T2[None])
    assert D.shape == (6, 6) and torch.allclose(D, se3_distance(T2[None], T[:, None]))
    assert torch.allclose(D.diagonal(), se3_distance(T, T2))


def test_random_rotations_uniform() -> None:
    R = random_rotations(20000, dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    assert torch.allclose(torch.linalg.det(R), torch.ones(20000, dtype=torch.float64))
    # Haar measure: E[R] = 0 and the trace has mean 0 with variance 1
    assert R.mean(0).abs().max() < 0.02
    tr = R.diagonal(dim1=-2, dim2=-1).sum(-1)
    assert abs(tr.mean()) < 0.03 and abs(tr.var() - 1.0) < 0.05
    # a wrong (e.g. Euler-angle) sampler would fail the rotation-angle distribution:
    ang = torch.arccos(((tr - 1) / 2).clamp(-1, 1))
    hist = torch.histc(ang, bins=10, min=0, max=math.pi) / len(ang)
    edges = torch.linspace(0, math.pi, 11, dtype=torch.float64)
    cdf = (edges - torch.sin(edges)) / math.pi
    assert (hist - (cdf[1:] - cdf[:-1])).abs().max() < 0.01
