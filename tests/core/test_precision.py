"""Precision paths: the float32/float64 reference is unchanged; the bfloat16 fast path is
the same function (exact when run in float64) and close to float32 when run in bfloat16."""

from __future__ import annotations

import math
import os
import shutil
import warnings
from pathlib import Path

import pytest
import torch

from equigrasp import EquiGraspFlow, EquiGraspFlowConfig
from equigrasp.core import fast
from equigrasp.core.flow import integrate
from equigrasp.core.lie import random_rotations, so3_exp, so3_log, to_homogeneous

from . import make_fp32_reference as mkref
from .helpers import SMALL, cloud, model, rigid, transform_points, transform_poses

REFERENCE = Path(__file__).parent / "data" / "fp32_reference.safetensors"
D = torch.float64


def _shipped() -> EquiGraspFlow | None:
    from equigrasp.pretrained import MODELS_DIR

    for name in ("full", "full_so3_moments"):
        if (MODELS_DIR / name / "config.json").is_file():
            return EquiGraspFlow.from_pretrained(MODELS_DIR / name).eval()
    return None


def _moment_model(dtype: torch.dtype, config: EquiGraspFlowConfig | None = None) -> EquiGraspFlow:
    """A seeded model with moment channels and non-zero moment weights."""
    cfg = config or EquiGraspFlowConfig(moment_channels=True)
    m = model(EquiGraspFlowConfig(**{**cfg.to_dict(), "moment_channels": True}), dtype=dtype)
    with torch.no_grad():
        g = torch.Generator().manual_seed(9)
        w = torch.randn(m.field.moment_weight.shape, generator=g, dtype=dtype)
        m.field.moment_weight.copy_(0.05 * w)
    return m.eval()


def _pose_errors(A: torch.Tensor, B: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-grasp translation (mm) and rotation (degrees) differences of ``(..., 4, 4)``."""
    dt = (A[..., :3, 3] - B[..., :3, 3]).double().norm(dim=-1) * 1000.0
    rel = A[..., :3, :3].double().transpose(-1, -2) @ B[..., :3, :3].double()
    return dt.flatten(), so3_log(rel).norm(dim=-1).rad2deg().flatten()


# ----------------------------------------------------------------- full precision unchanged
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_full_precision_outputs_unchanged(dtype: torch.dtype) -> None:
    """Sampling, encoding and the loss's gradients equal the saved outputs of the code
    before the fast path existed, to rounding. Not bitwise: the same PyTorch, kernel set
    (``make_fp32_reference.kernels``, the file's metadata) and thread count on another CPU
    model (an AMD EPYC against the one that wrote the file) differ in the last bits."""
    from safetensors import safe_open

    name = str(dtype).removeprefix("torch.")
    with safe_open(str(REFERENCE), framework="pt") as f:
        keys = [k for k in f.keys() if k.startswith(name + "/")]  # noqa: SIM118
        ref = {k.split("/")[1]: f.get_tensor(k) for k in keys}
    now = mkref.outputs(dtype)
    assert set(now) == set(ref)
    tol = 1e-5 if dtype == torch.float32 else 1e-11
    for key, value in now.items():
        scale = float(ref[key].abs().max())
        assert float((value - ref[key]).abs().max()) <= tol * scale, key


def test_explicit_full_precision_is_the_default() -> None:
    m = _moment_model(torch.float32, SMALL)
    P = cloud(64, 3, dtype=torch.float32)
    a = m.sample(P, 6, generator=torch.Generator().manual_seed(0))
    b = m.sample(P, 6, generator=torch.Generator().manual_seed(0), precision="full")
    assert torch.equal(a, b)
    m.precision = "bf16"
    c = m.sample(P, 6, generator=torch.Generator().manual_seed(0))
    d = m.sample(P, 6, generator=torch.Generator().manual_seed(0), precision="bf16")
    assert torch.equal(c, d)
    assert not torch.equal(a, c)


# ----------------------------------------------------- the fast path computes the same function
def test_fast_so3_exp_matches_reference() -> None:
    g = torch.Generator().manual_seed(0)
    w = torch.randn(500, 3, dtype=D, generator=g) * 2.0
    w[:20] *= 1e-9  # near the identity
    w[20:40] *= math.pi / w[20:40].norm(dim=-1, keepdim=True)  # half turns
    assert (fast.so3_exp(w) - so3_exp(w)).abs().max() < 1e-14
    w32 = w.float()
    assert (fast.so3_exp(w32) - so3_exp(w32)).abs().max() < 2e-6


@pytest.mark.parametrize("solver", ["rkmk4", "euler"])
def test_fast_integrator_matches_reference(solver: str) -> None:
    m = _moment_model(D, SMALL)
    P = cloud(64, 4, batch=2)
    scaled, _ = m._normalise(P)
    z, _ = m.encoder(scaled)
    field = m._guided_field(z, 2.0, moment=m.moments(scaled))
    g = torch.Generator().manual_seed(1)
    R0 = random_rotations(2, 7, dtype=D, generator=g)
    x0 = torch.randn(2, 7, 3, dtype=D, generator=g)
    R1, x1 = integrate(field, R0, x0, 5, solver)
    R2, x2 = fast.integrate(field, R0, x0, 5, solver)
    assert (R1 - R2).abs().max() < 1e-12 and (x1 - x2).abs().max() < 1e-12
    assert (x1 - x0).abs().max() > 1e-2  # the poses moved


@pytest.mark.parametrize("beta", [2.0, 1.0, 0.0])
@pytest.mark.parametrize("moments", [True, False])
def test_fast_guided_field_matches_reference_in_float64(beta: float, moments: bool) -> None:
    """With ``low=float64`` the fast field (time folded into the first layer's weights, one
    8-input matmul for pose and moment channels) is the reference field to rounding."""
    m = _moment_model(D, SMALL) if moments else model(SMALL)
    P = cloud(64, 5, batch=2)
    scaled, _ = m._normalise(P)
    z, _ = m.encoder(scaled)
    moment = m.moments(scaled) if moments else None
    ref = m._guided_field(z, beta, moment=moment)
    cond = m.field.condition(z, moment=moment)
    fst = fast.guided_field(m.field, cond, beta, chunk=4, low=D)
    g = torch.Generator().manual_seed(2)
    R, x = random_rotations(2, 9, dtype=D, generator=g), torch.randn(2, 9, 3, dtype=D, generator=g)
    for t in (0.0, 0.3, 1.0):
        (w0, v0), (w1, v1) = ref(t, R, x), fst(t, R, x)
        assert (w0 - w1).abs().max() < 1e-12 * w0.abs().max()
        assert (v0 - v1).abs().max() < 1e-12 * v0.abs().max()


def test_fast_encoder_and_field_forward_match_reference_in_float64() -> None:
    m = _moment_model(D)
    P = cloud(100, 6, batch=2)
    scaled, _ = m._normalise(P)
    z0, graphs = m.encoder(scaled)
    z1, graphs1 = fast.encode(m.encoder, scaled, low=D)
    for a, b in zip(graphs, graphs1, strict=True):
        assert torch.equal(a.sort(-1).values, b.sort(-1).values)
    assert (z0 - z1).abs().max() < 1e-12 * z0.abs().max()
    cond = m.field.condition(z0, moment=m.moments(scaled)).index(torch.tensor([0, 1, 1, 0]))
    g = torch.Generator().manual_seed(3)
    pose = torch.cat(
        (random_rotations(4, dtype=D, generator=g), torch.randn(4, 3, 1, dtype=D, generator=g)), -1
    )
    t = torch.rand(4, dtype=D, generator=g)
    (w0, v0), (w1, v1) = m.field(t, pose, cond), fast.field_forward(m.field, t, pose, cond, D)
    assert (w0 - w1).abs().max() < 1e-12 * w0.abs().max()
    assert (v0 - v1).abs().max() < 1e-12 * v0.abs().max()


def test_fast_loss_gradients_match_reference_in_float64() -> None:
    """The fast encoder and field carry gradients to every parameter (float64, ``low=D``)."""
    m = _moment_model(D, EquiGraspFlowConfig(k=10, p_uncond=0.0))
    P = cloud(80, 7, batch=2)
    gen = torch.Generator().manual_seed(0)
    grasps = [m.sample(P[i], 5, steps=2, generator=gen) for i in (0, 1)]
    scaled, _ = m._normalise(P)
    for use_fast in (False, True):
        m.zero_grad()
        if use_fast:
            z, _ = fast.encode(m.encoder, scaled, low=D)
        else:
            z, _ = m.encoder(scaled)
        cond = m.field.condition(z, moment=m.moments(scaled)).index(torch.tensor([0, 1, 1]))
        pose = torch.cat((grasps[0][:3, :3, :3], grasps[1][:3, :3, 3:] * 8.0), -1)
        t = torch.tensor([0.1, 0.5, 0.9], dtype=D)
        if use_fast:
            w, v = fast.field_forward(m.field, t, pose, cond, D)
        else:
            w, v = m.field(t, pose, cond)
        ((w**2).sum() + (v**3).sum()).backward()
        grads = {k: p.grad.clone() for k, p in m.named_parameters()}
        if not use_fast:
            ref = grads
    for k, g in grads.items():
        assert (g - ref[k]).abs().max() <= 1e-10 * (1.0 + ref[k].abs().max()), k


# ------------------------------------------------------------ bfloat16 close to float32
def test_bf16_field_close_to_float32() -> None:
    """Relative L2 error of the guided field (the shipped model if present, else a random
    paper-size model): measured 0.6-1.3% for ``w`` and 0.3-0.5% for ``v``."""
    m = _shipped() or _moment_model(torch.float32)
    P = cloud(1024, 8, dtype=torch.float32)[None]
    scaled, _ = m._normalise(P)
    with torch.no_grad():
        z, _ = m.encoder(scaled)
        moment = m.moments(scaled) if m.config.moment_channels else None
        ref = m._guided_field(z, 2.0, moment=moment)
        fst = fast.guided_field(m.field, m.field.condition(z, moment=moment), 2.0)
        g = torch.Generator().manual_seed(4)
        R, x = random_rotations(1, 200, generator=g), torch.randn(1, 200, 3, generator=g)
        for t in (0.0, 0.5, 1.0):
            (w0, v0), (w1, v1) = ref(t, R, x), fst(t, R, x)
            assert float((w1 - w0).norm() / w0.norm()) < 0.03
            assert float((v1 - v0).norm() / v0.norm()) < 0.015
        z1, _ = fast.encode(m.encoder, scaled)
        assert float((z1 - z).norm() / z.norm()) < 0.015  # measured 0.5%
        # the public encode on that path: the same code (B, C_z, 3)
        assert torch.equal(m.encode(P, precision="bf16"), z1.transpose(-1, -2))
        assert torch.equal(m.encode(P), z.transpose(-1, -2))


def test_bf16_samples_close_to_float32() -> None:
    """Same prior samples: median distance between the float32 and bf16 grasps (measured
    0.3 mm / 0.07 deg on the shipped model; a few chaotic grasps reach ~3 mm)."""
    m = _shipped() or _moment_model(torch.float32)
    P = cloud(1024, 9, dtype=torch.float32)
    with torch.no_grad():
        a = m.sample(P, 100, generator=torch.Generator().manual_seed(0))
        b = m.sample(P, 100, generator=torch.Generator().manual_seed(0), precision="bf16")
    dt, dr = _pose_errors(a, b)
    assert float(dt.median()) < 1.5 and float(dr.median()) < 0.4
    assert float((dt > 10.0).float().mean()) <= 0.03


def test_bf16_equivariance_bounded() -> None:
    """``sample(T P, T T0)`` against ``T sample(P, T0)`` in bf16 (same graph): measured median
    0.16-0.56 mm and 0.06-0.12 deg over three motions (float32: 0.005-0.3 mm)."""
    m = _shipped() or _moment_model(torch.float32)
    P = cloud(1024, 5, dtype=torch.float32)
    g = torch.Generator().manual_seed(0)
    T0 = to_homogeneous(random_rotations(40, generator=g), P.mean(0) + 0.05 * torch.randn(40, 3))
    with torch.no_grad():
        _, graphs = m.encode(P[None], return_graphs=True)
        a = m.sample(P, 40, initial=T0, graphs=graphs, precision="bf16")
        for seed in range(2):
            R, x = rigid(200 + seed, torch.float32)
            b = m.sample(
                transform_points(R, x, P),
                40,
                initial=transform_poses(R, x, T0),
                graphs=graphs,
                precision="bf16",
            )
            dt, dr = _pose_errors(b, transform_poses(R, x, a))
            assert float(dt.median()) < 2.0 and float(dr.median()) < 0.5


def _loss_and_grads(
    m: EquiGraspFlow, precisions: tuple[str, ...]
) -> dict[str, tuple[float, torch.Tensor]]:
    """The loss and its flattened gradient at each precision, same clouds, grasps and draws."""
    m.train()
    P = cloud(256, 10, batch=2, dtype=torch.float32)
    g = torch.Generator().manual_seed(5)
    grasps = [
        to_homogeneous(random_rotations(100, generator=g), P[i, :100] + 0.01) for i in range(2)
    ]
    out = {}
    for prec in precisions:
        m.zero_grad()
        loss = m.loss(P, grasps, generator=torch.Generator().manual_seed(6), precision=prec)
        loss.backward()
        out[prec] = (float(loss.detach()), torch.cat([p.grad.flatten() for p in m.parameters()]))
    m.eval()
    return out


def test_bf16_loss_close_to_float32() -> None:
    out = _loss_and_grads(_moment_model(torch.float32), ("full", "bf16"))
    (l0, a), (l1, b) = out["full"], out["bf16"]
    assert abs(l1 - l0) < 0.01 * l0
    assert float(torch.nn.functional.cosine_similarity(a, b, dim=0)) > 0.995
    assert float((a - b).norm() / a.norm()) < 0.1


# ------------------------------------------------------------- fast32: the same in float32
def test_fast32_is_float32_up_to_rounding() -> None:
    """``fast32`` (the fast path, float32 matmuls) against the float32 reference, same prior
    samples and batches: measured code 1.3e-6 relative, grasps 6e-5 mm median (2e-3 mm max),
    loss 1.2e-7 and gradients 1e-6 relative, where bf16 is 4e-4 and 1e-2."""
    m = _shipped() or _moment_model(torch.float32)
    P = cloud(1024, 9, dtype=torch.float32)
    with torch.no_grad():
        a = m.sample(P, 100, generator=torch.Generator().manual_seed(0))
        b = m.sample(P, 100, generator=torch.Generator().manual_seed(0), precision="fast32")
        za, zb = m.encode(P), m.encode(P, precision="fast32")
        scaled, _ = m._normalise(P[None])
        z_fast, _ = fast.encode(m.encoder, scaled, low=torch.float32)
    assert torch.equal(zb, z_fast.transpose(-1, -2))  # the fast path, not the reference
    assert not torch.equal(za, zb)
    assert float((za - zb).norm() / za.norm()) < 2e-5
    dt, dr = _pose_errors(a, b)
    assert float(dt.max()) < 0.05 and float(dr.max()) < 0.02
    out = _loss_and_grads(m, ("full", "fast32"))
    (l0, g0), (l1, g1) = out["full"], out["fast32"]
    assert abs(l1 - l0) < 1e-5 * l0
    assert float((g1 - g0).norm() / g0.norm()) < 1e-4


def test_fast32_equivariance_as_float32() -> None:
    """``sample(T P, T T0)`` against ``T sample(P, T0)`` on the fast32 path (same graph): the
    float32 reference's error, not bf16's (0.16-0.56 mm median)."""
    m = _shipped() or _moment_model(torch.float32)
    P = cloud(1024, 5, dtype=torch.float32)
    g = torch.Generator().manual_seed(0)
    T0 = to_homogeneous(random_rotations(40, generator=g), P.mean(0) + 0.05 * torch.randn(40, 3))
    R, x = rigid(200, torch.float32)
    errors = {}
    with torch.no_grad():
        _, graphs = m.encode(P[None], return_graphs=True)
        for prec in ("full", "fast32"):
            a = m.sample(P, 40, initial=T0, graphs=graphs, precision=prec)
            b = m.sample(
                transform_points(R, x, P),
                40,
                initial=transform_poses(R, x, T0),
                graphs=graphs,
                precision=prec,
            )
            dt, dr = _pose_errors(b, transform_poses(R, x, a))
            errors[prec] = float(dt.median()), float(dr.median())
    (t0, r0), (t1, r1) = errors["full"], errors["fast32"]
    assert t1 < 2.0 * t0 + 0.005 and r1 < 2.0 * r0 + 0.002, errors


@pytest.mark.slow
@pytest.mark.skipif(
    shutil.which(os.environ.get("CXX", "g++")) is None, reason="torch.compile needs a C++ compiler"
)
def test_compiled_field_matches_eager() -> None:
    m = _moment_model(torch.float32)
    fw = fast.FieldWeights.of(m.field)
    g = torch.Generator().manual_seed(7)
    try:
        with torch.no_grad():
            for n in (5, 17):
                h0 = torch.randn(2, 1, n, 3, fw.time.shape[0], generator=g)
                fast.compile_field(False)
                w0, v0 = fw.finish(h0)
                fast.compile_field(True)
                w1, v1 = fw.finish(h0)
                assert float((w1 - w0).norm() / w0.norm()) < 1e-2
                assert float((v1 - v0).norm() / v0.norm()) < 1e-2
    finally:
        fast.compile_field(False)


@pytest.mark.slow
@pytest.mark.skipif(
    shutil.which(os.environ.get("CXX", "g++")) is None, reason="torch.compile needs a C++ compiler"
)
def test_compiled_encoder_matches_eager_in_float64() -> None:
    """compile_encoder: the fast encoder's output and its gradients to every encoder
    parameter and the points are those of the eager kernels, in float64 (``low=D``); the
    chunks are larger then, so several chunk boundaries move too."""
    m = _moment_model(D, EquiGraspFlowConfig(k=10))
    P = cloud(150, 11, batch=2)
    scaled, _ = m._normalise(P)
    results = []
    try:
        for compiled in (False, True):
            fast.compile_encoder(compiled)
            m.zero_grad()
            x = scaled.clone().requires_grad_(True)
            z, _ = fast.encode(m.encoder, x, chunk_elements=3000 if compiled else None, low=D)
            w = torch.randn(z.shape, dtype=D, generator=torch.Generator().manual_seed(5))
            ((z * w).sum() + (z**2).sum()).backward()
            grads = {k: p.grad.clone() for k, p in m.encoder.named_parameters()}
            results.append((z.detach(), x.grad.clone(), grads))
    finally:
        fast.compile_encoder(False)
    (z0, x0, g0), (z1, x1, g1) = results
    assert fast._EDGE_KERNELS["compiled"] is False
    assert (z1 - z0).abs().max() < 1e-12 * z0.abs().max()
    assert (x1 - x0).abs().max() < 1e-10 * x0.abs().max()
    for k, ref in g0.items():
        assert (g1[k] - ref).abs().max() <= 1e-10 * (1.0 + ref.abs().max()), k


# ------------------------------------------------------------------------------ bad input
def test_bad_precision_is_a_value_error() -> None:
    m = model(SMALL, dtype=torch.float32)
    P = cloud(64, 3, dtype=torch.float32)
    with pytest.raises(ValueError, match="precision"):
        m.sample(P, 2, precision="fp16")
    with pytest.raises(ValueError, match="float32 model"):
        model(SMALL).sample(cloud(64, 3), 2, precision="bf16")
    with pytest.raises(ValueError, match="precision='fast32' needs a float32 model"):
        model(SMALL).sample(cloud(64, 3), 2, precision="fast32")
    G = [to_homogeneous(random_rotations(2), torch.zeros(2, 3))]
    with pytest.raises(ValueError, match="precision"):
        m.loss(P[None], G, precision="bfloat16")


# ------------------------------------------------------- CPUs without native bfloat16
ICE_LAKE = "processor\t: 0\nflags\t\t: fpu sse avx2 avx512f avx512bw avx512_vnni\n"
SAPPHIRE_RAPIDS = "flags\t\t: fpu avx512f avx512_bf16 amx_bf16 amx_tile amx_int8\n"
NEOVERSE_V1 = "processor\t: 0\nFeatures\t: fp asimd sve bf16 i8mm\n"


def test_cpu_has_bf16_reads_the_flags_line() -> None:
    assert fast.cpu_has_bf16(SAPPHIRE_RAPIDS)
    assert fast.cpu_has_bf16(NEOVERSE_V1)
    assert not fast.cpu_has_bf16(ICE_LAKE)
    assert not fast.cpu_has_bf16("model name\t: avx512_bf16 in a name, not a flag\n")
    assert not fast.cpu_has_bf16("")


@pytest.mark.parametrize("native", [True, False, None])
def test_bf16_without_native_matmuls_warns_once(
    native: bool | None, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(fast, "native_bf16", lambda: native)
    monkeypatch.setattr(fast, "_WARNED_SLOW_BF16", [False])
    m = model(SMALL, dtype=torch.float32)
    P = cloud(64, 3, dtype=torch.float32)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m.sample(P, 2, precision="bf16")
        m.sample(P, 2, precision="bf16")
        m.sample(P, 2)
    slow = [w for w in caught if "native bfloat16" in str(w.message)]
    assert len(slow) == (1 if native is False else 0)
    assert all("'fast32' is the same path in float32" in str(w.message) for w in slow)
    # a model without fast32 (the baselines) is pointed to full; fast32 itself never warns
    monkeypatch.setattr(fast, "_WARNED_SLOW_BF16", [False])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fast.check_precision("fast32", torch.float32)
        fast.check_precision("bf16", torch.float32, allowed=("full", "bf16"))
    slow = [str(w.message) for w in caught if "native bfloat16" in str(w.message)]
    assert len(slow) == (1 if native is False else 0)
    assert all("use 'full'" in w and "fast32" not in w for w in slow)
    # full precision never warns, and a CUDA model is not a CPU's concern
    monkeypatch.setattr(fast, "_WARNED_SLOW_BF16", [False])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fast.check_precision("full", torch.float32)
        fast.check_precision("bf16", torch.float32, device=torch.device("cuda"))
    assert not [w for w in caught if "native bfloat16" in str(w.message)]
