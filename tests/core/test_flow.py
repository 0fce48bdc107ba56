"""Prior, geodesic path, flow-matching targets and the SO(3) x R^3 solvers."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from scipy.integrate import solve_ivp

from equigrasp.core.flow import (
    flow_matching_targets,
    geodesic_path,
    guided,
    integrate,
    sample_prior,
)
from equigrasp.core.lie import hat, random_rotations, so3_exp, so3_log

D = torch.float64


def _start(n: int = 6, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return random_rotations(n, dtype=D, generator=g), torch.randn(n, 3, dtype=D, generator=g)


@pytest.mark.parametrize("solver", ["euler", "rkmk4"])
def test_constant_spatial_velocity_is_exact(solver: str) -> None:
    R0, x0 = _start()
    w = torch.tensor([0.4, -1.1, 0.7], dtype=D)
    v = torch.tensor([0.1, 0.2, -0.3], dtype=D)
    R, x = integrate(lambda t, R, x: (w.expand(len(R), 3), v.expand(len(R), 3)), R0, x0, 7, solver)
    assert (R - so3_exp(w) @ R0).abs().max() < 1e-13
    assert (x - (x0 + v)).abs().max() < 1e-13


@pytest.mark.parametrize("solver", ["euler", "rkmk4"])
def test_constant_body_velocity_is_exact(solver: str) -> None:
    """Spatial w = R w_b (state dependent): exact solution R0 exp([w_b])."""
    R0, x0 = _start()
    wb = torch.tensor([1.2, 0.3, -0.8], dtype=D)

    def field(t: float, R: torch.Tensor, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return R @ wb, torch.zeros_like(x)

    R, _ = integrate(field, R0, x0, 10, solver)
    assert (R - R0 @ so3_exp(wb)).abs().max() < 1e-12


def _nonlinear_field(
    t: float, R: torch.Tensor, x: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """A smooth, time-varying, state-dependent field (no closed form)."""
    e1 = torch.tensor([1.0, 0.0, 0.0], dtype=R.dtype)
    b = torch.tensor([0.5, -0.2, 1.0], dtype=R.dtype)
    w = np.sin(2 * t) * e1 + np.cos(t) * (R @ b) + 0.3 * x
    v = R[..., :, 2] - 0.5 * x + t**2 * e1
    return w, v


def _reference(R0: torch.Tensor, x0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The same ODE as a flat 12-dim ODE (dR/dt = [w] R) solved by DOP853 at tight tolerance."""
    n = len(R0)

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        R = torch.from_numpy(y[: 9 * n].reshape(n, 3, 3))
        x = torch.from_numpy(y[9 * n :].reshape(n, 3))
        w, v = _nonlinear_field(t, R, x)
        return np.concatenate([(hat(w) @ R).reshape(-1).numpy(), v.reshape(-1).numpy()])

    y0 = np.concatenate([R0.reshape(-1).numpy(), x0.reshape(-1).numpy()])
    sol = solve_ivp(rhs, (0.0, 1.0), y0, method="DOP853", rtol=1e-13, atol=1e-13)
    y = sol.y[:, -1]
    return torch.from_numpy(y[: 9 * n].reshape(n, 3, 3)), torch.from_numpy(y[9 * n :].reshape(n, 3))


@pytest.mark.parametrize(("solver", "lo", "hi"), [("euler", 1.7, 2.3), ("rkmk4", 12.0, 20.0)])
def test_convergence_order(solver: str, lo: float, hi: float) -> None:
    R0, x0 = _start(4, 1)
    R_ref, x_ref = _reference(R0, x0)
    steps = [8, 16, 32, 64] if solver == "rkmk4" else [32, 64, 128, 256]
    errs = []
    for n in steps:
        R, x = integrate(_nonlinear_field, R0, x0, n, solver)
        rot_err = so3_log(R_ref.transpose(-1, -2) @ R).norm(dim=-1)
        errs.append(float(torch.sqrt(rot_err**2 + ((x - x_ref) ** 2).sum(-1)).max()))
        # the solver stays on SO(3)
        eye = torch.eye(3, dtype=D)
        assert (R.transpose(-1, -2) @ R - eye).abs().max() < 1e-12
    ratios = [a / b for a, b in itertools.pairwise(errs)]
    assert all(lo < r < hi for r in ratios), (errs, ratios)


def test_targets_are_path_derivatives() -> None:
    g = torch.Generator().manual_seed(2)
    R0, R1 = random_rotations(2, 32, dtype=D, generator=g)
    x0, x1 = torch.randn(2, 32, 3, dtype=D, generator=g)
    w_star, v_star = flow_matching_targets(R0, x0, R1, x1)
    eps = 1e-6
    for t in [0.0 + 2 * eps, 0.3, 0.77, 1.0 - 2 * eps]:
        tt = torch.full((32,), t, dtype=D)
        Ra, xa = geodesic_path(R0, x0, R1, x1, tt - eps)
        Rb, xb = geodesic_path(R0, x0, R1, x1, tt + eps)
        w_fd = so3_log(Rb @ Ra.transpose(-1, -2)) / (2 * eps)  # spatial angular velocity
        v_fd = (xb - xa) / (2 * eps)
        assert (w_fd - w_star).abs().max() < 1e-6
        assert (v_fd - v_star).abs().max() < 1e-6
    # endpoints of the path
    Rs, xs = geodesic_path(R0, x0, R1, x1, torch.zeros(32, dtype=D))
    Re, xe = geodesic_path(R0, x0, R1, x1, torch.ones(32, dtype=D))
    assert torch.allclose(Rs, R0) and torch.allclose(xs, x0)
    assert (Re - R1).abs().max() < 1e-12 and torch.allclose(xe, x1)
    # integrating the (constant) target field carries the prior sample to the data sample
    R, x = integrate(lambda t, R, x: (w_star, v_star), R0, x0, 3, "rkmk4")
    assert (R - R1).abs().max() < 1e-12 and (x - x1).abs().max() < 1e-12


def test_prior_and_guidance() -> None:
    g = torch.Generator().manual_seed(3)
    R, x = sample_prior((5000,), D, generator=g, mean=torch.tensor([1.0, 2.0, 3.0], dtype=D))
    assert R.shape == (5000, 3, 3) and x.shape == (5000, 3)
    assert (x.mean(0) - torch.tensor([1.0, 2.0, 3.0], dtype=D)).abs().max() < 0.05
    assert (x.std(0) - 1).abs().max() < 0.05
    a = lambda t, R, x: (torch.ones_like(x), 2 * torch.ones_like(x))  # noqa: E731
    b = lambda t, R, x: (torch.zeros_like(x), torch.ones_like(x))  # noqa: E731
    w, v = guided(a, b, 2.5)(0.0, R[:3], x[:3])
    assert torch.allclose(w, torch.full_like(w, 2.5)) and torch.allclose(v, torch.full_like(v, 3.5))


def test_integrate_rejects_bad_arguments() -> None:
    R0, x0 = _start()
    f = lambda t, R, x: (torch.zeros_like(x), torch.zeros_like(x))  # noqa: E731
    with pytest.raises(ValueError, match="solver"):
        integrate(f, R0, x0, 5, "rk45")
    with pytest.raises(ValueError, match="steps"):
        integrate(f, R0, x0, 0)
