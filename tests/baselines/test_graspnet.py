"""6-DOF GraspNet cVAE baseline: shapes, frames, loss, parameter count, persistence,
determinism, config checks and a small learning run."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import roma
import torch

from equigrasp import _io
from equigrasp.baselines import build_model, load_model, model_config
from equigrasp.baselines.graspnet import (
    FORMAT,
    GraspNetConfig,
    GraspNetVAE,
    quaternion_to_matrix,
)
from equigrasp.core.lie import random_rotations, to_homogeneous
from equigrasp.core.model import EquiGraspFlow, EquiGraspFlowConfig

D = torch.float64

#: A reduced-width model for fast tests (clouds of >= 16 points).
SMALL = GraspNetConfig(
    npoint=(16, 8),
    radius=(0.04, 0.08),
    nsample=(16, 8),
    sa_widths=((16, 16, 32), (32, 32, 64), (64, 64, 128)),
    fc_widths=(128, 128),
    grasps_per_cloud=16,
)


pytestmark = pytest.mark.usefixtures("one_thread")


def _cloud(n: int, seed: int, batch: int = 1, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    scale = torch.tensor([0.08, 0.05, 0.03], dtype=dtype)
    return torch.randn(batch, n, 3, dtype=dtype, generator=g) * scale + 0.3


def _grasps(n: int, seed: int, centre: torch.Tensor) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    R = random_rotations(n, dtype=centre.dtype, generator=g)
    x = centre + 0.05 * torch.randn(n, 3, dtype=centre.dtype, generator=g)
    return to_homogeneous(R, x)


def _model(seed: int = 0, dtype: torch.dtype = torch.float32, **kw) -> GraspNetVAE:
    torch.manual_seed(seed)
    return GraspNetVAE(SMALL, **kw).to(dtype)


def _train_a_little(m: GraspNetVAE, pts: torch.Tensor, grasps: list, steps: int = 25) -> None:
    """A few Adam steps, enough for the BatchNorm running statistics to follow the batches
    (after 3 steps they are 27% of the way from their init, and a small network can then be
    dead in eval mode, its samples the same for every latent)."""
    opt = torch.optim.Adam(m.parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(5)
    m.train()
    for _ in range(steps):
        opt.zero_grad()
        m.loss(pts, grasps, generator=g).backward()
        opt.step()
    m.eval()


# ---------------------------------------------------------------------- shapes and frames
def test_output_shapes() -> None:
    m = _model()
    pts = _cloud(64, 0, batch=2)
    grasps = [_grasps(5, 1, pts[0].mean(0)), _grasps(30, 2, pts[1].mean(0))]
    loss, parts = m.loss(pts, grasps, return_parts=True)
    assert loss.shape == () and loss.requires_grad
    assert set(parts) == {"reconstruction", "confidence", "kl", "control_point_l1"}
    total = parts["reconstruction"] + parts["confidence"] + parts["kl"]
    torch.testing.assert_close(loss.detach(), total)
    out, conf = m.sample(pts, 7, return_confidence=True)
    assert out.shape == (2, 7, 4, 4) and conf.shape == (2, 7)
    assert bool(((conf > 0) & (conf < 1)).all())
    R = out[..., :3, :3]
    torch.testing.assert_close(
        R @ R.transpose(-1, -2), torch.eye(3).expand_as(R), atol=1e-5, rtol=0
    )
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(2, 7), atol=1e-5, rtol=0)
    assert out[..., 3, :].tolist() == [[[0.0, 0.0, 0.0, 1.0]] * 7] * 2
    single = m.sample(pts[0], 3)
    assert single.shape == (3, 4, 4)
    assert m.training  # sample() restores the mode


def test_quaternion_to_matrix_matches_roma() -> None:
    q = torch.nn.functional.normalize(torch.randn(50, 4, dtype=D), dim=-1)  # w, x, y, z
    ref = roma.unitquat_to_rotmat(torch.cat((q[:, 1:], q[:, :1]), -1))  # roma: x, y, z, w
    torch.testing.assert_close(quaternion_to_matrix(q), ref, rtol=0, atol=1e-12)


def test_translation_is_relative_to_the_cloud_centre() -> None:
    m = _model(dtype=D).eval()
    pts = _cloud(64, 3, dtype=D)
    shift = torch.tensor([0.5, -1.0, 2.0], dtype=D)
    z = torch.randn(1, 6, 2, dtype=D, generator=torch.Generator().manual_seed(0))
    a = m.sample(pts, 6, latent=z)
    b = m.sample(pts + shift, 6, latent=z)
    torch.testing.assert_close(b[..., :3, 3], a[..., :3, 3] + shift, rtol=0, atol=1e-10)
    torch.testing.assert_close(b[..., :3, :3], a[..., :3, :3], rtol=0, atol=1e-10)


# ---------------------------------------------------------------------- loss
def test_loss_is_the_original_formula() -> None:
    """Recompute the loss from the model's parts with the same random draws."""
    m = _model(dtype=D).eval()  # eval: BatchNorm statistics do not depend on the batch
    pts = _cloud(64, 4, dtype=D)
    gt = _grasps(6, 5, pts[0].mean(0))
    loss, parts = m.loss(pts, [gt], generator=torch.Generator().manual_seed(9), return_parts=True)
    mu = pts.mean(1)
    c = pts - mu
    gc = gt.clone()
    gc[:, :3, 3] -= mu
    rows = torch.zeros(6, dtype=torch.long)
    g = torch.Generator().manual_seed(9)  # 6 <= grasps_per_cloud: no subset drawn
    z_mu, z_lv = m.posterior(c, rows, gc)
    z = z_mu + torch.randn(6, 2, generator=g, dtype=D) * torch.exp(0.5 * z_lv)
    q, t, conf = m.decode(c, rows, z)
    cp = torch.as_tensor(m.control_points, dtype=D)
    pred = cp @ quaternion_to_matrix(q).transpose(-1, -2) + t[:, None]
    target = cp @ gc[:, :3, :3].transpose(-1, -2) + gc[:, None, :3, 3]
    l1 = (pred - target).abs().sum(-1).mean(-1)
    kl = -0.5 * (1 + z_lv - z_mu**2 - z_lv.exp()).sum(-1).mean()
    expected = (l1 * conf).mean() - 1.0 * conf.log().mean() + 0.01 * kl
    torch.testing.assert_close(loss, expected, rtol=1e-12, atol=0)
    torch.testing.assert_close(parts["control_point_l1"], l1.mean(), rtol=1e-12, atol=0)


def test_loss_uses_at_most_grasps_per_cloud() -> None:
    m = _model()
    seen: list[int] = []
    m.head_q.register_forward_hook(lambda mod, inp, out: seen.append(inp[0].shape[0]))
    pts = _cloud(64, 0, batch=2)
    m.loss(pts, [_grasps(40, 1, pts[0].mean(0)), _grasps(3, 2, pts[1].mean(0))])
    assert seen == [16 + 3]


def test_loss_bad_input() -> None:
    m = _model()
    pts = _cloud(64, 0, batch=2)
    gt = _grasps(4, 1, pts[0].mean(0))
    with pytest.raises(ValueError, match="2 point clouds"):
        m.loss(pts, [gt])
    with pytest.raises(ValueError, match=r"grasps\[1\] is empty"):
        m.loss(pts, [gt, gt[:0]])
    with pytest.raises(ValueError, match="at least 2"):
        m.loss(pts[:1], [gt[:1]])
    with pytest.raises(ValueError, match="needs at least as many"):
        m.loss(pts[:, :10], [gt, gt])
    with pytest.raises(ValueError, match="NaN"):
        m.loss(pts * float("nan"), [gt, gt])


# ---------------------------------------------------------------------- size
def _sa_params(widths: list[int]) -> int:
    """Linear layers without bias, each followed by a BatchNorm (scale and shift)."""
    return sum(a * b + 2 * b for a, b in itertools.pairwise(widths))


def _backbone_params(extra: int) -> int:
    return (
        _sa_params([3 + 3 + extra, 64, 64, 128])  # relative xyz + xyz + extra features
        + _sa_params([3 + 128, 128, 128, 256])
        + _sa_params([3 + 256, 256, 256, 512])
        + (512 * 1024 + 1024 + 2 * 1024)  # FC + BatchNorm
        + (1024 * 1024 + 1024 + 2 * 1024)
    )


def test_parameter_count_and_checkpoint_size(tmp_path: Path) -> None:
    m = GraspNetVAE()
    encoder = _backbone_params(16) + 2 * (1024 * 2 + 2)  # flattened 4x4 grasp; mu, logvar
    decoder = _backbone_params(2) + (1024 * 4 + 4) + (1024 * 3 + 3) + (1024 + 1)
    assert (encoder, decoder) == (1_929_220, 1_932_424)
    assert sum(p.numel() for p in m.parameters()) == encoder + decoder == 3_861_644
    sampler = sum(
        p.numel() for k, p in m.named_parameters() if not k.startswith(("encoder.", "latent."))
    )
    assert sampler == decoder
    m.save_pretrained(tmp_path / "sampler")
    size = (tmp_path / "sampler" / "model.safetensors").stat().st_size
    assert decoder * 4 < size <= 10 * 2**20
    m.save_pretrained(tmp_path / "full", include_encoder=True)
    assert (tmp_path / "full" / "model.safetensors").stat().st_size > (encoder + decoder) * 4


# ---------------------------------------------------------------------- persistence
def test_save_load_round_trip(tmp_path: Path) -> None:
    m = _model()
    pts = _cloud(64, 0, batch=2)
    grasps = [_grasps(8, 1, pts[0].mean(0)), _grasps(8, 2, pts[1].mean(0))]
    _train_a_little(m, pts, grasps)  # moves weights and BatchNorm statistics off their init
    ref = m.sample(pts, 5, generator=torch.Generator().manual_seed(3))

    d = m.save_pretrained(tmp_path / "sampler", metadata={"step": 3})
    cfg = json.loads((d / "config.json").read_text())
    assert cfg["format"] == FORMAT == "equigrasp-baseline-v1"
    assert cfg["model_type"] == "graspnet" and cfg["includes_encoder"] is False
    assert cfg["metadata"] == {"step": 3} and cfg["config"] == SMALL.to_dict()
    for f in ("config.json", "model.safetensors"):
        assert (d / f).stat().st_mode & 0o777 == _io.file_mode()
    assert sorted(p.name for p in d.iterdir()) == ["config.json", "model.safetensors"]
    back = load_model(d)
    assert isinstance(back, GraspNetVAE) and not back.training and not back.has_encoder
    assert torch.equal(back.sample(pts, 5, generator=torch.Generator().manual_seed(3)), ref)
    with pytest.raises(ValueError, match="sampler-only"):
        back.loss(pts, grasps)
    with pytest.raises(ValueError, match="no encoder"):
        back.save_pretrained(tmp_path / "x", include_encoder=True)

    full = GraspNetVAE.from_pretrained(m.save_pretrained(tmp_path / "full", include_encoder=True))
    assert full.has_encoder
    g1, g2 = torch.Generator().manual_seed(4), torch.Generator().manual_seed(4)
    assert torch.equal(full.loss(pts, grasps, generator=g1), m.loss(pts, grasps, generator=g2))
    assert torch.equal(full.sample(pts, 5, generator=torch.Generator().manual_seed(3)), ref)
    as64 = GraspNetVAE.from_pretrained(tmp_path / "full", dtype=D)
    assert as64.head_q.weight.dtype == D
    torch.testing.assert_close(
        as64.sample(pts.double(), 5, generator=torch.Generator().manual_seed(3)).float(),
        ref,
        atol=1e-4,
        rtol=0,
    )


def test_load_errors_and_dispatch(tmp_path: Path) -> None:
    d = _model().save_pretrained(tmp_path / "m")
    cfg = json.loads((d / "config.json").read_text())
    with pytest.raises(FileNotFoundError, match=r"config\.json"):
        load_model(tmp_path / "missing")
    (d / "config.json").write_text(json.dumps({**cfg, "model_type": "nope"}))
    with pytest.raises(ValueError, match="unknown baseline model_type 'nope'"):
        load_model(d)
    (d / "config.json").write_text(json.dumps({**cfg, "includes_encoder": True}))
    with pytest.raises(ValueError, match="do not match its config"):
        GraspNetVAE.from_pretrained(d)
    (d / "config.json").write_text("{")
    with pytest.raises(ValueError, match="corrupt model config"):
        GraspNetVAE.from_pretrained(d)
    (d / "config.json").write_text(json.dumps(cfg))
    (d / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="corrupt weights"):
        GraspNetVAE.from_pretrained(d)
    # an EquiGraspFlow folder goes to EquiGraspFlow.from_pretrained
    flow = EquiGraspFlow(
        EquiGraspFlowConfig(encoder_widths=(5, 5, 6, 7, 8), z_channels=9, k=8, field_hidden=(12,))
    )
    assert isinstance(load_model(flow.save_pretrained(tmp_path / "flow")), EquiGraspFlow)


# ---------------------------------------------------------------------- sampling
def test_sampling_is_deterministic_for_a_generator() -> None:
    m = _model()
    pts = _cloud(64, 0, batch=2)
    _train_a_little(m, pts, [_grasps(8, 1, pts[0].mean(0)), _grasps(8, 2, pts[1].mean(0))])
    a = m.sample(pts, 9, generator=torch.Generator().manual_seed(11))
    b = m.sample(pts, 9, generator=torch.Generator().manual_seed(11))
    c = m.sample(pts, 9, generator=torch.Generator().manual_seed(12))
    assert torch.equal(a, b) and not torch.equal(a, c)
    # the generator draws the latents z ~ N(0, I) as one (B, n, 2) tensor
    z = torch.randn(2, 9, 2, generator=torch.Generator().manual_seed(11))
    assert torch.equal(m.sample(pts, 9, latent=z), a)
    # one cloud alone: the same function (a batch of other shape may round differently)
    torch.testing.assert_close(m.sample(pts[1], 9, latent=z[1]), a[1], rtol=1e-5, atol=1e-6)
    # chunking the decoder passes changes nothing but rounding
    chunked = GraspNetVAE(SMALL, sample_chunk=4).eval()
    chunked.load_state_dict(m.state_dict())
    torch.testing.assert_close(chunked.sample(pts, 9, latent=z), a, rtol=0, atol=1e-6)
    # a model in training mode samples with its running statistics too
    m.train()
    assert torch.equal(m.sample(pts, 9, generator=torch.Generator().manual_seed(11)), a)


def test_sample_options() -> None:
    m = _model().eval()
    pts = _cloud(64, 0)
    g = torch.Generator().manual_seed(0)
    out = m.sample(pts, 2, generator=g, steps=20, guidance=2.0, solver="rkmk4", graphs=None)
    assert out.shape == (1, 2, 4, 4)
    with pytest.raises(ValueError, match="initial"):
        m.sample(pts, 2, initial=torch.eye(4).repeat(1, 2, 1, 1))
    with pytest.raises(ValueError, match="num_grasps"):
        m.sample(pts, 0)
    with pytest.raises(ValueError, match=r"latent must have shape \(1, 2, 2\)"):
        m.sample(pts, 2, latent=torch.zeros(3, 2))


def test_bf16_loss_and_gradients_follow_float32() -> None:
    """The bfloat16 backbones give the float32 loss to bf16's precision, with the same random
    draws, and the same gradient of the float32 heads. (Deeper into the backbones the two
    gradients part more, cosine ~0.6 at the first layer of this small random network:
    BatchNorm over 21 pairs and the max-pools' arg-max choices amplify bf16's rounding.
    That they still train alike is :func:`test_learns_on_two_objects_in_bf16`.)"""
    pts = _cloud(128, 3, batch=2)
    grasps = [_grasps(12, 4, pts[0].mean(0)), _grasps(9, 5, pts[1].mean(0))]
    out = {}
    for precision in ("full", "bf16"):
        m = _model(7).train()
        loss, parts = m.loss(
            pts,
            grasps,
            generator=torch.Generator().manual_seed(2),
            return_parts=True,
            precision=precision,
        )
        loss.backward()
        grad = torch.cat([p.grad.flatten() for n, p in m.named_parameters() if "head" in n])
        out[precision] = (loss.detach(), parts, grad)
        assert loss.dtype == torch.float32
    (l32, p32, g32), (l16, p16, g16) = out["full"], out["bf16"]
    assert torch.isclose(l16, l32, rtol=0.03), (l16, l32)
    assert torch.isclose(p16["control_point_l1"], p32["control_point_l1"], rtol=0.03)
    cos = torch.nn.functional.cosine_similarity(g16, g32, dim=0)
    assert cos > 0.98, cos
    m = _model()
    _train_a_little(m, pts, grasps)
    a = m.sample(pts, 4, generator=torch.Generator().manual_seed(0))
    b = m.sample(pts, 4, generator=torch.Generator().manual_seed(0), precision="bf16")
    assert b.dtype == torch.float32
    assert (a[..., :3, 3] - b[..., :3, 3]).abs().max() < 2e-3  # metres
    assert (a[..., :3, :3] - b[..., :3, :3]).abs().max() < 0.02


def test_bad_precision_is_a_one_line_error() -> None:
    m = _model()
    pts = _cloud(64, 0)
    with pytest.raises(ValueError, match=r"^precision must be one of \('full', 'bf16'\)"):
        m.loss(pts, [_grasps(4, 0, pts[0].mean(0))], precision="fp8")
    with pytest.raises(ValueError, match="precision must be one of"):
        m.sample(pts, 2, precision="half")
    with pytest.raises(ValueError, match="precision must be one of"):  # EquiGraspFlow's own
        m.sample(pts, 2, precision="fast32")
    m64 = _model(dtype=torch.float64)
    with pytest.raises(ValueError, match="precision='bf16' needs a float32 model"):
        m64.sample(pts.double(), 2, precision="bf16")


# ---------------------------------------------------------------------- config
def test_config_round_trip_and_checks() -> None:
    d = GraspNetConfig().to_dict()
    json.dumps(d)
    assert GraspNetConfig.from_dict(d) == GraspNetConfig()
    assert d["sa_widths"] == [[64, 64, 128], [128, 128, 256], [256, 256, 512]]
    with pytest.raises(ValueError, match="unknown GraspNet config keys: \\['wdith'\\]"):
        GraspNetConfig.from_dict({"wdith": 3})
    for bad, match in [
        ({"radius": (0.02, -1.0)}, "radius"),
        ({"npoint": (16, 32)}, "npoint"),
        ({"sa_widths": ((8,), (8,))}, "sa_widths"),
        ({"kl_weight": -1.0}, "kl_weight"),
        ({"grasps_per_cloud": 0}, "grasps_per_cloud"),
        ({"latent_size": 0}, "latent_size"),
        ({"fc_widths": ()}, "fc_widths"),
    ]:
        with pytest.raises(ValueError, match=match):
            GraspNetConfig(**bad)


def test_build_model_dispatches_on_type() -> None:
    m = build_model({"type": "graspnet", "latent_size": 3, "fc_widths": [64]})
    assert isinstance(m, GraspNetVAE) and m.config.latent_size == 3
    assert m.head_q.in_features == 64
    assert isinstance(build_model({"k": 8, "z_channels": 9}), EquiGraspFlow)
    with pytest.raises(ValueError, match=r"model\.type"):
        build_model({"type": "graspnett"})
    with pytest.raises(ValueError, match="unknown GraspNet config keys"):
        build_model({"type": "graspnet", "k": 8})
    kind, cfg = model_config({"type": "graspnet", "kl_weight": 0.1})
    assert kind == "graspnet" and cfg == GraspNetConfig(kl_weight=0.1)
    with pytest.raises(ValueError, match="radius"):
        model_config({"type": "graspnet", "radius": [0.02]})


# ---------------------------------------------------------------------- learning
def _learning_run(
    steps: int, n_grasps: int, seed: int = 0, precision: str = "full"
) -> dict[str, float]:
    """Train the small model on two procedural objects with synthetic antipodal grasps."""
    from equigrasp.data.pointcloud import sample_surface
    from equigrasp.data.synthetic import synthetic_record
    from equigrasp.metrics import emd

    recs = [synthetic_record("mug", 0, n_grasps), synthetic_record("bowl", 1, n_grasps)]
    pts = torch.tensor(
        np.stack([sample_surface(r.mesh, 128, rng=i) for i, r in enumerate(recs)]),
        dtype=torch.float32,
    )
    gts = [torch.as_tensor(r.grasps, dtype=torch.float32) for r in recs]
    m = _model(seed)

    def emd_now() -> float:
        gen = m.sample(pts, n_grasps, generator=torch.Generator().manual_seed(0))
        return float(np.mean([emd(gen[i], gts[i], seed=i) for i in range(2)]))

    before = emd_now()
    opt = torch.optim.Adam(m.parameters(), lr=2e-3)
    g = torch.Generator().manual_seed(1)
    l1, losses = [], []
    for _ in range(steps):
        loss, parts = m.loss(pts, gts, generator=g, return_parts=True, precision=precision)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        l1.append(float(parts["control_point_l1"]))
    k = 25
    # every generated grasp at one labelled grasp: what an untrained-but-placed sampler gets
    const = float(np.mean([emd(gt[:1].expand(len(gt), 4, 4), gt) for gt in gts]))
    return {
        "emd_before": before,
        "emd_after": emd_now(),
        "emd_constant": const,
        "loss_first": float(np.mean(losses[:k])),
        "loss_last": float(np.mean(losses[-k:])),
        "l1_first": float(np.mean(l1[:k])),
        "l1_last": float(np.mean(l1[-k:])),
    }


def _learning_runs(steps: int, precision: str = "full") -> dict[str, float]:
    """:func:`_learning_run` averaged over two seeds: one float32 run's final EMD depends on
    its rounding (runs whose float64 twins agree to 1e-11 end 0.45 to 0.87 of the
    constant sampler's EMD), so one seed alone sits too close to any threshold."""
    runs = [_learning_run(steps, 16, seed=s, precision=precision) for s in (0, 1)]
    return {k: float(np.mean([r[k] for r in runs])) for k in runs[0]}


def test_learns_on_two_objects() -> None:
    r = _learning_runs(steps=150)
    assert r["loss_last"] < 0.5 * r["loss_first"], r
    assert r["l1_last"] < 0.8 * r["l1_first"], r
    assert r["emd_after"] < 0.6 * r["emd_before"], r
    assert r["emd_after"] < 0.85 * r["emd_constant"], r


def test_learns_on_two_objects_in_bf16() -> None:
    r = _learning_runs(steps=150, precision="bf16")
    assert r["loss_last"] < 0.5 * r["loss_first"], r
    assert r["l1_last"] < 0.8 * r["l1_first"], r
    assert r["emd_after"] < 0.6 * r["emd_before"], r
    assert r["emd_after"] < 0.85 * r["emd_constant"], r


@pytest.mark.slow
def test_learns_on_two_objects_longer() -> None:
    r = _learning_runs(steps=600)
    assert r["l1_last"] < 0.6 * r["l1_first"], r
    assert r["emd_after"] < 0.5 * r["emd_before"], r
    assert r["emd_after"] < 0.7 * r["emd_constant"], r
