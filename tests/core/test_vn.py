"""VN layers, encoder and field: fast path == plain reference, and exact equivariance."""

from __future__ import annotations

import pytest
import torch

from equigrasp.core import vn
from equigrasp.core.lie import random_rotations
from equigrasp.core.vn import VNLinearLeakyReLU, knn, vn_leaky_relu

from . import reference as ref
from .helpers import SMALL, cloud, model, rigid

D = torch.float64


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(((a - b).abs().max() / b.abs().max()).detach())


def test_leaky_relu_matches_definition_and_is_equivariant() -> None:
    torch.manual_seed(0)
    layer = VNLinearLeakyReLU(7, 5).to(D)
    V = torch.randn(11, 3, 7, dtype=D)
    out = layer(V)
    assert _rel(out, ref.leaky(layer, V)) < 1e-14
    R = random_rotations(dtype=D, generator=torch.Generator().manual_seed(1))
    assert (layer(R @ V) - R @ out).abs().max() < 1e-13
    # both branches of the nonlinearity are exercised
    q, d = V @ layer.weight.t(), V @ layer.direction.t()
    dots = (q * d).sum(-2)
    assert (dots > 0).any() and (dots < 0).any()
    # shared direction
    shared = VNLinearLeakyReLU(7, 5, shared=True).to(D)
    assert shared.direction.shape == (1, 7)
    assert _rel(shared(V), ref.leaky(shared, V)) < 1e-14
    # slope 1 is the identity nonlinearity
    assert torch.equal(vn_leaky_relu(q, d, slope=1.0), q)


def test_knn_matches_broadcast() -> None:
    f = torch.randn(2, 300, 12, dtype=D)
    a = knn(f, 17).sort(-1).values
    b = ref.knn_broadcast(f, 17).sort(-1).values
    assert torch.equal(a, b)
    assert (a == torch.arange(300).view(1, 300, 1)).any(-1).all()  # self included


@pytest.mark.parametrize("threads", [1, 2, 3])
def test_select_nearest_threads_agree_with_a_full_sort(threads: int) -> None:
    g = torch.Generator().manual_seed(3)
    dist = torch.rand(3, 1001, 257, generator=g, dtype=D)  # row blocks of unequal size
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(threads)
        idx = vn.select_nearest(dist, 9)
    finally:
        torch.set_num_threads(before)
    assert idx.shape == (3, 1001, 9) and idx.dtype == torch.int64
    expect = dist.argsort(-1)[..., :9].sort(-1).values
    assert torch.equal(idx.sort(-1).values, expect)


@pytest.mark.parametrize("config", [None, SMALL], ids=["paper", "small"])
def test_encoder_fast_path_matches_reference(config) -> None:
    m = model(config)
    P = cloud(300, 1, batch=2) * m.config.position_scale
    z_fast, graphs = m.encoder(P)
    z_ref = ref.encode(m, P)
    assert z_fast.shape == (2, 3, m.config.z_channels)
    assert _rel(z_fast, z_ref) < 1e-10
    # kNN graphs agree with the broadcast graph (sets of neighbours)
    assert torch.equal(graphs[0].sort(-1).values, ref.knn_broadcast(P, m.config.k).sort(-1).values)


def test_encoder_equivariance() -> None:
    m = model()
    P = cloud(256, 2)
    z = m.encode(P.unsqueeze(0))
    assert z.shape == (1, 341, 3)
    for seed in range(3):
        R, x = rigid(seed + 10)
        zr = m.encode((P @ R.T + x).unsqueeze(0))
        assert (zr - z @ R.T).abs().max() / z.abs().max() < 1e-12


def test_field_fast_path_matches_reference_and_is_equivariant() -> None:
    m = model()
    g = torch.Generator().manual_seed(3)
    z = torch.randn(2, 3, 341, dtype=D, generator=g)
    R = random_rotations(2, 7, dtype=D, generator=g)
    x = torch.randn(2, 7, 3, dtype=D, generator=g)
    t = torch.rand(2, 7, dtype=D, generator=g)
    pose = torch.cat((R, x.unsqueeze(-1)), -1)
    w, v = m.field(t, pose, m.field.condition(z))
    w_ref, v_ref = ref.field(m, t, R, x, z.unsqueeze(1))
    assert _rel(w, w_ref) < 1e-12 and _rel(v, v_ref) < 1e-12
    # null condition == zero z
    w0, _v0 = m.field(t, pose, m.field.condition(None, batch=2))
    w0r, _ = ref.field(m, t, R, x, torch.zeros(2, 1, 3, 341, dtype=D))
    assert _rel(w0, w0r) < 1e-12
    # equivariance: u(t, R'z, R'T) = R' u(t, z, T); pose vectors rotate as vectors
    Rp = random_rotations(dtype=D, generator=g)
    pose_r = Rp @ pose
    wr, vr = m.field(t, pose_r, m.field.condition(Rp @ z))
    assert (wr - w @ Rp.T).abs().max() < 1e-12 and (vr - v @ Rp.T).abs().max() < 1e-12
    # a generic (non-equivariant) perturbation would show: the output really depends on z
    assert (w - w0).abs().max() > 1e-3


@pytest.mark.slow
def test_compiled_kernels_match_eager() -> None:
    """The opt-in torch.compile'd per-edge kernels compute the same function and gradients."""
    from equigrasp.core import vn

    m = model(SMALL)
    P = cloud(200, 4, batch=2) * m.config.position_scale
    z0, _ = m.encoder(P)
    (z0 * z0).sum().backward()
    g0 = {k: p.grad.clone() for k, p in m.encoder.named_parameters()}
    m.zero_grad()
    try:
        vn.compile_kernels(True)
        z1, _ = m.encoder(P)
        (z1 * z1).sum().backward()
    finally:
        vn.compile_kernels(False)
    assert _rel(z1, z0) < 1e-12
    for k, p in m.encoder.named_parameters():
        assert _rel(p.grad, g0[k]) < 1e-10, k
