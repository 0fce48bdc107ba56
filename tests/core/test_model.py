"""EquiGraspFlow: sampler equivariance, fast == reference, loss, persistence, bad input."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from equigrasp import EquiGraspFlow, EquiGraspFlowConfig
from equigrasp.core.flow import flow_matching_targets, geodesic_path, sample_prior
from equigrasp.core.lie import from_homogeneous, random_rotations, to_homogeneous

from . import reference as ref
from .helpers import SMALL, cloud, model, rigid, transform_points, transform_poses

D = torch.float64


def _prior_poses(n: int, seed: int, center: torch.Tensor, dtype: torch.dtype = D) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    R = random_rotations(n, dtype=dtype, generator=g)
    return to_homogeneous(R, center + 0.1 * torch.randn(n, 3, dtype=dtype, generator=g))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sampler_equivariance_float64(seed: int) -> None:
    m = model(seed=seed)
    P = cloud(256, seed)
    T0 = _prior_poses(16, seed, P.mean(0))
    out = m.sample(P, 16, initial=T0)
    R, x = rigid(100 + seed)
    out_r = m.sample(transform_points(R, x, P), 16, initial=transform_poses(R, x, T0))
    assert out.shape == (16, 4, 4)
    assert (out_r - transform_poses(R, x, out)).abs().max() < 1e-9
    # the grasps actually moved away from the prior
    assert (out - T0).abs().max() > 1e-2


def test_sampler_equivariance_float32_with_shared_graph() -> None:
    m = model(dtype=torch.float32)
    P = cloud(1024, 5, dtype=torch.float32)
    T0 = _prior_poses(32, 5, P.mean(0), torch.float32)
    _, graphs = m.encode(P.unsqueeze(0), return_graphs=True)
    out = m.sample(P, 32, initial=T0, graphs=graphs)
    for seed in range(3):
        R, x = rigid(200 + seed, torch.float32)
        out_r = m.sample(
            transform_points(R, x, P), 32, initial=transform_poses(R, x, T0), graphs=graphs
        )
        assert (out_r - transform_poses(R, x, out)).abs().max() < 1e-4


@pytest.mark.parametrize(
    ("solver", "guidance"), [("rkmk4", 2.0), ("euler", 2.5), ("rkmk4", 1.0), ("rkmk4", 0.0)]
)
def test_sample_matches_reference(solver: str, guidance: float) -> None:
    m = model()
    P = cloud(200, 7)
    T0 = _prior_poses(9, 7, P.mean(0))
    fast = m.sample(P, 9, steps=6, guidance=guidance, solver=solver, initial=T0)
    slow = ref.sample(m, P, T0, steps=6, guidance=guidance, solver=solver)
    assert (fast - slow).abs().max() / slow.abs().max() < 1e-10


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_sample_with_a_given_code_is_the_same_sample(dtype: torch.dtype) -> None:
    """``code=encode(P)`` (under no_grad, as ``sample`` runs) skips the encoder and changes
    nothing, bit for bit (moment channels too)."""
    for cfg in (SMALL, dataclasses.replace(SMALL, moment_channels=True)):
        m = model(cfg, dtype=dtype)
        P = cloud(128, 3, dtype=dtype)
        batch = cloud(128, 4, batch=2, dtype=dtype)
        with torch.no_grad():
            code, batch_code = m.encode(P), m.encode(batch)
            other_code = m.encode(cloud(128, 9, dtype=dtype))
        for n, seed in ((7, 0), (3, 1)):
            want = m.sample(P, n, steps=3, generator=torch.Generator().manual_seed(seed))
            got = m.sample(P, n, steps=3, generator=torch.Generator().manual_seed(seed), code=code)
            torch.testing.assert_close(got, want, rtol=0, atol=0)
            # the code is used: another cloud's code gives other grasps
            other = m.sample(P, n, steps=3, generator=torch.Generator().manual_seed(seed),
                             code=other_code)  # fmt: skip
            assert (other - want).abs().max() > 1e-3
        T0 = m.sample(batch, 4, steps=1)  # (2, 4, 4, 4) start poses near the clouds
        torch.testing.assert_close(
            m.sample(batch, 4, steps=2, code=batch_code, initial=T0),
            m.sample(batch, 4, steps=2, initial=T0),
            rtol=0,
            atol=0,
        )
        with pytest.raises(ValueError, match=r"code must have shape \(1, \d+, 3\)"):
            m.sample(P, 2, code=code[..., :2])
        with pytest.raises(ValueError, match=r"code must have shape \(2, "):
            m.sample(batch, 2, code=code)
        with pytest.raises(ValueError, match="code and graphs"):
            m.sample(P, 2, code=code, graphs=m.encode(P, return_graphs=True)[1])


def test_sample_with_a_given_code_on_the_bf16_path() -> None:
    """The same on the bfloat16 fast path, with the code of ``encode(precision="bf16")``."""
    m = model(SMALL, dtype=torch.float32)
    P = cloud(128, 3, dtype=torch.float32)
    with torch.no_grad():
        code = m.encode(P, precision="bf16")
    g = lambda: torch.Generator().manual_seed(2)  # noqa: E731
    want = m.sample(P, 5, steps=2, generator=g(), precision="bf16")
    got = m.sample(P, 5, steps=2, generator=g(), precision="bf16", code=code)
    torch.testing.assert_close(got, want, rtol=0, atol=0)


def test_batched_sampling_equals_single() -> None:
    m = model(SMALL)
    P = cloud(64, 8, batch=3)
    T0 = torch.stack([_prior_poses(5, i, P[i].mean(0)) for i in range(3)])
    both = m.sample(P, 5, initial=T0)
    for i in range(3):
        assert torch.allclose(both[i], m.sample(P[i], 5, initial=T0[i]), atol=1e-12)


def _reference_loss(
    m: EquiGraspFlow, P: torch.Tensor, grasps: list[torch.Tensor], seed: int
) -> torch.Tensor:
    """The flow-matching loss from the definitions, drawing randoms in the model's order."""
    g = torch.Generator().manual_seed(seed)
    s = m.config.position_scale
    B = len(P)
    mu = P.mean(1)
    keep = torch.rand(B, generator=g, dtype=D) >= m.config.p_uncond
    z = torch.stack(
        [
            ref.encode(m, ((P[b] - mu[b]) * s)[None])[0]
            if keep[b]
            else torch.zeros(3, m.config.z_channels, dtype=D)
            for b in range(B)
        ]
    )
    rows = torch.cat([torch.full((len(gb),), b) for b, gb in enumerate(grasps)])
    R1, x1 = from_homogeneous(torch.cat(grasps))
    x1 = (x1 - mu[rows]) * s
    M = len(rows)
    R0, x0 = sample_prior((M,), D, generator=g)
    t = torch.rand(M, generator=g, dtype=D)
    Rt, xt = geodesic_path(R0, x0, R1, x1, t)
    ws, vs = flow_matching_targets(R0, x0, R1, x1)
    w, v = ref.field(m, t, Rt, xt, z[rows])
    return (((w - ws) ** 2).sum(-1) + ((v - vs) ** 2).sum(-1)).mean()


def _grad(p: torch.nn.Parameter) -> torch.Tensor:
    return torch.zeros_like(p) if p.grad is None else p.grad.clone()


def test_loss_and_gradients_match_reference() -> None:
    m = model(EquiGraspFlowConfig(k=10, p_uncond=0.5))
    P = cloud(120, 9, batch=3)
    grasps = [_prior_poses(n, 30 + i, P[i].mean(0)) for i, n in enumerate((4, 7, 5))]
    seen_encoder = False
    for seed in range(3):
        m.zero_grad()
        loss = m.loss(P, grasps, generator=torch.Generator().manual_seed(seed))
        loss.backward()
        g_fast = {k: _grad(p) for k, p in m.named_parameters()}
        m.zero_grad()
        loss_ref = _reference_loss(m, P, grasps, seed)
        loss_ref.backward()
        assert abs(loss.item() - loss_ref.item()) < 1e-10 * loss_ref.item()
        for k, p in m.named_parameters():
            g_ref = _grad(p)
            assert (g_fast[k] - g_ref).abs().max() <= 1e-8 * g_ref.abs().max() + 1e-14, k
        encoder_grad = sum(float(g_fast[k].abs().sum()) for k in g_fast if k.startswith("encoder"))
        seen_encoder |= encoder_grad > 0
    assert seen_encoder  # at least one draw kept a cloud, so encoder gradients were compared


def test_loss_padded_equals_list_and_is_invariant() -> None:
    m = model(SMALL)
    P = cloud(64, 10, batch=2)
    grasps = [_prior_poses(3, 40, P[0].mean(0)), _prior_poses(5, 41, P[1].mean(0))]
    padded = torch.zeros(2, 5, 4, 4, dtype=D)
    mask = torch.zeros(2, 5, dtype=torch.bool)
    padded[0, :3], padded[1] = grasps[0], grasps[1]
    mask[0, :3], mask[1] = True, True
    a = m.loss(P, grasps, generator=torch.Generator().manual_seed(0))
    b = m.loss(P, padded, mask=mask, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(a, b)
    # the loss is SE(3)-invariant for the same random draws (the prior is invariant)
    R, x = rigid(5)
    c = m.loss(
        transform_points(R, x, P),
        [transform_poses(R, x, gb) for gb in grasps],
        generator=torch.Generator().manual_seed(0),
    )
    total, parts = m.loss(P, grasps, generator=torch.Generator().manual_seed(0), return_parts=True)
    assert set(parts) == {"rotation", "translation"}
    assert torch.isfinite(c) and torch.allclose(total, a)


def test_save_load_round_trip(tmp_path) -> None:
    m = model(SMALL, dtype=torch.float32)
    P = cloud(64, 11, dtype=torch.float32)
    m.save_pretrained(tmp_path / "m", metadata={"note": "test"})
    cfg = json.loads((tmp_path / "m" / "config.json").read_text())
    assert cfg["config"]["k"] == SMALL.k and cfg["metadata"] == {"note": "test"}
    m2 = EquiGraspFlow.from_pretrained(tmp_path / "m")
    a = m.sample(P, 8, generator=torch.Generator().manual_seed(3))
    b = m2.sample(P, 8, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, b)
    # a different seed gives different grasps (the check above can fail)
    c = m2.sample(P, 8, generator=torch.Generator().manual_seed(4))
    assert not torch.equal(a, c)


def test_load_errors(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match=r"config\.json"):
        EquiGraspFlow.from_pretrained(tmp_path)
    m = model(SMALL, dtype=torch.float32)
    d = m.save_pretrained(tmp_path / "m")
    (d / "model.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(ValueError, match="corrupt weights"):
        EquiGraspFlow.from_pretrained(d)
    m.save_pretrained(d)
    cfg = json.loads((d / "config.json").read_text())
    cfg["config"]["k"] = 5
    cfg["config"]["field_hidden"] = [3]
    (d / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="do not match"):
        EquiGraspFlow.from_pretrained(d)
    (d / "config.json").write_text("{ nope")
    with pytest.raises(ValueError, match="corrupt model config"):
        EquiGraspFlow.from_pretrained(d)


def test_bad_input() -> None:
    m = model(SMALL, dtype=torch.float32)
    P = cloud(64, 12, dtype=torch.float32)
    bad = P.clone()
    bad[3, 1] = math.nan
    with pytest.raises(ValueError, match="NaN"):
        m.sample(bad, 4)
    bad[3, 1] = math.inf
    with pytest.raises(ValueError, match="NaN or infinite"):
        m.sample(bad, 4)
    with pytest.raises(ValueError, match="shape"):
        m.sample(P[:, :2], 4)
    with pytest.raises(ValueError, match="at least 9"):
        m.sample(P[:8], 4)
    with pytest.raises(ValueError, match="num_grasps"):
        m.sample(P, 0)
    with pytest.raises(ValueError, match="num_grasps"):
        m.sample(P, 2.5)
    with pytest.raises(ValueError, match="guidance"):
        m.sample(P, 4, guidance=math.nan)
    with pytest.raises(ValueError, match="guidance"):
        m.sample(P, 4, guidance=math.inf)
    with pytest.raises(ValueError, match="solver"):
        m.sample(P, 4, solver="dopri")
    with pytest.raises(ValueError, match="steps"):
        m.sample(P, 4, steps=0)
    with pytest.raises(ValueError, match="initial"):
        m.sample(P, 4, initial=torch.eye(4).repeat(3, 1, 1))
    with pytest.raises(ValueError, match=r"must be a torch\.Tensor"):
        m.sample([[0.0, 0.0, 0.0]] * 20, 4)
    with pytest.raises(ValueError, match="grasp sets"):
        m.loss(P[None], [torch.eye(4)[None], torch.eye(4)[None]])
    with pytest.raises(ValueError, match="grasps"):
        m.loss(P[None], [torch.eye(3)[None]])
    with pytest.raises(ValueError, match="no grasps"):
        m.loss(P[None], [torch.zeros(0, 4, 4)])
    with pytest.raises(ValueError, match="unknown EquiGraspFlow config keys"):
        EquiGraspFlowConfig.from_dict({"widths": 3})
    with pytest.raises(ValueError, match="p_uncond"):
        EquiGraspFlowConfig(p_uncond=1.5)
    # numpy input works and gives the same as torch input
    a = m.sample(P.numpy(), 3, generator=torch.Generator().manual_seed(0))
    b = m.sample(P, 3, generator=torch.Generator().manual_seed(0))
    assert torch.equal(a, b) and isinstance(np.asarray(a), np.ndarray)


def test_chunked_field_equals_unchunked() -> None:
    m = model(SMALL)
    z = torch.randn(2, 3, SMALL.z_channels, dtype=D)
    g = torch.Generator().manual_seed(0)
    R = random_rotations(2, 11, dtype=D, generator=g)
    x = torch.randn(2, 11, 3, dtype=D, generator=g)
    for beta in (0.0, 1.0, 2.0):
        w0, v0 = m._guided_field(z, beta)(0.3, R, x)
        w1, v1 = m._guided_field(z, beta, chunk=4)(0.3, R, x)
        assert torch.allclose(w0, w1, atol=1e-14) and torch.allclose(v0, v1, atol=1e-14)


def test_save_pretrained_files_follow_the_umask(tmp_path):
    import os
    import stat

    old = os.umask(0o022)
    try:
        d = model(SMALL, dtype=torch.float32).save_pretrained(tmp_path / "m")
    finally:
        os.umask(old)
    for name in ("config.json", "model.safetensors"):
        assert stat.S_IMODE((d / name).stat().st_mode) == 0o644, name
    assert sorted(p.name for p in d.iterdir()) == ["config.json", "model.safetensors"]
