"""Moment channels (``moment_channels=True``, not in the paper): exact equivariance, the
zero-weight start equals the paper model, the fast sampler equals a plain reference, and the
channels carry what the odd VN code cannot: the axis of a point-symmetric cloud."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from equigrasp import EquiGraspFlow
from equigrasp.core.lie import from_homogeneous, random_rotations, to_homogeneous

from .helpers import SMALL, cloud, model, rigid, transform_points, transform_poses

D = torch.float64
MOM = dataclasses.replace(SMALL, moment_channels=True)


def _moment_model(seed: int = 0, config=MOM) -> EquiGraspFlow:
    m = model(config, seed=seed)
    with torch.no_grad():
        g = torch.Generator().manual_seed(seed + 50)
        m.field.moment_weight.copy_(torch.randn(m.field.moment_weight.shape, generator=g))
    return m


def _prior(n: int, seed: int, center: torch.Tensor) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    R = random_rotations(n, dtype=D, generator=g)
    return to_homogeneous(R, center + 0.1 * torch.randn(n, 3, dtype=D, generator=g))


@pytest.mark.parametrize("seed", [0, 1])
def test_moment_sampler_equivariance_float64(seed: int) -> None:
    m = _moment_model(seed)
    P = cloud(128, seed)
    T0 = _prior(12, seed, P.mean(0))
    out = m.sample(P, 12, initial=T0)
    R, x = rigid(300 + seed)
    out_r = m.sample(transform_points(R, x, P), 12, initial=transform_poses(R, x, T0))
    assert (out_r - transform_poses(R, x, out)).abs().max() < 1e-9
    assert (out - T0).abs().max() > 1e-2


def test_zero_moment_weights_compute_the_paper_model() -> None:
    keep = {"p_uncond": 0.0}  # no null-condition drop, so the moments reach the loss
    paper = model(dataclasses.replace(SMALL, **keep), seed=3)
    mom = EquiGraspFlow(dataclasses.replace(MOM, **keep)).to(D)
    missing, unexpected = mom.load_state_dict(paper.state_dict(), strict=False)
    assert missing == ["field.moment_weight"] and not unexpected
    P = cloud(96, 4)
    T0 = _prior(8, 4, P.mean(0))
    assert (mom.sample(P, 8, initial=T0) - paper.sample(P, 8, initial=T0)).abs().max() < 1e-12
    grasps = paper.sample(P, 8, initial=T0)
    la = paper.loss(P[None], grasps[None], generator=torch.Generator().manual_seed(1))
    lb = mom.loss(P[None], grasps[None], generator=torch.Generator().manual_seed(1))
    assert abs(float(la.detach() - lb.detach())) < 1e-12
    # ... and the moment weights get a gradient, so training can move them off zero
    lb.backward()
    assert mom.field.moment_weight.grad.abs().max() > 0


def _plain_field(m: EquiGraspFlow, P: torch.Tensor, R: torch.Tensor, x: torch.Tensor, beta):
    """The guided field from the concatenated input channels, layer by layer (no fast path)."""
    s = m.config.position_scale
    scaled = (P - P.mean(0)) * s
    z = m.encoder(scaled[None])[0][0]  # (3, C_z)
    M = scaled.T @ scaled / len(P)
    fld = m.field

    def one(cond: bool) -> tuple[torch.Tensor, torch.Tensor]:
        pose = torch.cat((R, x.unsqueeze(-1)), -1)  # (n, 3, 4)
        zz = z.expand(len(R), 3, -1) if cond else torch.zeros(len(R), *z.shape, dtype=D)
        mp = M @ pose if cond else torch.zeros_like(pose)
        lift = torch.cat((zz, pose), -1) @ fld.lift.weight.t()
        lift = lift + mp @ fld.moment_weight[-1:].t()
        h = torch.cat((zz, pose, 0.4 * lift), -1) @ fld.layers[0].stacked().t()
        h = fld.layers[0].activate(h + mp @ fld.moment_weight[:-1].t())
        for layer in fld.layers[1:]:
            h = layer(h)
        out = fld.out(h)
        return out[..., 0], out[..., 1]

    (wc, vc), (wn, vn) = one(True), one(False)
    return (1 - beta) * wn + beta * wc, (1 - beta) * vn + beta * vc


@pytest.mark.parametrize("beta", [0.0, 1.0, 2.0])
def test_moment_field_matches_plain_reference(beta: float) -> None:
    m = _moment_model(5)
    P = cloud(80, 6)
    T0 = _prior(7, 6, P.mean(0))
    R, x = from_homogeneous(T0)
    s = m.config.position_scale
    xs = (x - P.mean(0)) * s
    scaled = (P - P.mean(0)) * s
    z = m.encoder(scaled[None])[0]
    u = m._guided_field(z, beta, moment=m.moments(scaled[None]))
    w, v = u(0.4, R[None], xs[None])
    w_ref, v_ref = _plain_field(m, P, R, xs, beta)
    assert (w[0] - w_ref).abs().max() < 1e-12 and (v[0] - v_ref).abs().max() < 1e-12


def test_moments_see_the_axis_of_a_point_symmetric_cloud() -> None:
    """For a cloud equal to its own point reflection the odd VN code is exactly zero, so a
    paper model samples the same grasps whatever the object's axis; the moment channels tell
    two such clouds with different axes apart."""
    half = cloud(64, 7) - cloud(64, 7).mean(0)
    sym = torch.cat((half, -half))  # P == -P as a set, mean 0
    R, _ = rigid(9)
    turned = sym @ R.T
    paper = model(SMALL, seed=1)
    assert paper.encode(sym).abs().max() < 1e-12
    T0 = _prior(6, 8, torch.zeros(3, dtype=D))
    gp = paper.sample(sym, 6, initial=T0) - paper.sample(turned, 6, initial=T0)
    assert gp.abs().max() < 1e-9  # blind: z = 0 for both
    mom = _moment_model(1)
    gm = mom.sample(sym, 6, initial=T0) - mom.sample(turned, 6, initial=T0)
    assert gm.abs().max() > 1e-2


def test_condition_needs_the_moment() -> None:
    m = _moment_model()
    z = torch.zeros(2, 3, MOM.z_channels, dtype=D)
    with pytest.raises(ValueError, match="moment of shape"):
        m.field.condition(z)
    with pytest.raises(ValueError, match="moment of shape"):
        m.field.condition(z, moment=torch.zeros(1, 3, 3, dtype=D))
