"""PoiNt-SE(3)-DiF baseline: shapes, the score as the energy's gradient, equivariance, the
denoising target, the Langevin sampler, persistence, size, configs and learning."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from equigrasp.baselines import build_model, load_model
from equigrasp.baselines.se3dif import SE3DiF, SE3DiFConfig, gripper_points
from equigrasp.core.lie import (
    random_rotations,
    so3_exp,
    so3_log,
    to_homogeneous,
)
from equigrasp.gripper import FINGER_BOX, PALM_BOX

D = torch.float64
CONFIGS = Path(__file__).resolve().parents[2] / "configs"
#: A small model for fast tests (MLP 4 x 64).
SMALL = dict(
    k=10,
    encoder_hidden=8,
    encoder_blocks=1,
    latent_channels=8,
    time_channels=16,
    mlp_width=64,
    mlp_layers=4,
    skip_layer=2,
    energy_hidden=64,
    sdf_points=64,
)


pytestmark = pytest.mark.usefixtures("one_thread")


def _small(dtype: torch.dtype = D, seed: int = 0, **kw) -> SE3DiF:
    torch.manual_seed(seed)
    return SE3DiF(**{**SMALL, **kw}).to(dtype)


def _cloud(b: int = 2, n: int = 64, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    scale = torch.tensor([0.06, 0.04, 0.03], dtype=D)
    return torch.randn(b, n, 3, generator=g, dtype=D) * scale + 0.2


def _grasps(b: int = 2, m: int = 5, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    R = random_rotations(b, m, dtype=D, generator=g)
    x = 0.2 + 0.08 * torch.randn(b, m, 3, generator=g, dtype=D)
    return to_homogeneous(R, x)


# ---------------------------------------------------------------------------- gripper points
def test_gripper_points_lie_on_the_fork_and_are_symmetric() -> None:
    g = gripper_points(30)
    assert g.shape == (30, 3)
    assert np.array_equal(g, gripper_points(30))
    assert np.all(g[:, 1] == 0.0)
    xf = (FINGER_BOX.lo[0] + FINGER_BOX.hi[0]) / 2.0
    stem = g[:6]
    assert np.all(stem[:, 0] == 0.0) and np.all(np.diff(stem[:, 2]) > 0)
    assert stem[:, 2].max() < PALM_BOX.hi[2]
    bar = g[6:18]
    assert np.allclose(bar[:, 2], PALM_BOX.hi[2]) and np.all(np.abs(bar[:, 0]) < xf)
    for fingers, sign in ((g[18:24], 1.0), (g[24:30], -1.0)):
        assert np.allclose(fingers[:, 0], sign * xf)
        assert np.all((fingers[:, 2] > PALM_BOX.hi[2]) & (fingers[:, 2] < FINGER_BOX.hi[2]))
    # mirror x -> -x maps the set onto itself
    mirrored = g * np.array([-1.0, 1.0, 1.0])
    d = np.linalg.norm(mirrored[:, None] - g[None], axis=-1).min(1)
    assert d.max() < 1e-12
    with pytest.raises(ValueError, match="n >= 5"):
        gripper_points(3)


# ---------------------------------------------------------------------------- shapes / checks
def test_output_shapes() -> None:
    m = _small()
    P, T = _cloud(), _grasps()
    assert m.energy(P, T, 0.3).shape == (2, 5)
    assert m.score(P, T, 0.3).shape == (2, 5, 6)
    assert m.sdf(P, P[:, :7]).shape == (2, 7)
    assert m.encode(P).shape == (2, SMALL["latent_channels"], 3)
    z, graphs = m.encode(P, return_graphs=True)
    assert torch.equal(z, m.encode(P, graphs=graphs))
    assert len(graphs) == 1 and graphs[0].shape == (2, 64, SMALL["k"])
    short = dict(noisy_steps=2, clean_steps=1, inner_steps=1)
    out = m.sample(P, 3, generator=torch.Generator().manual_seed(0), **short)
    assert out.shape == (2, 3, 4, 4) and out.dtype == D
    assert torch.allclose(out[..., 3, :], torch.tensor([0.0, 0, 0, 1], dtype=D))
    R = out[..., :3, :3]
    assert torch.allclose(R @ R.transpose(-1, -2), torch.eye(3, dtype=D).expand_as(R), atol=1e-9)
    one = m.sample(P[0], 3, generator=torch.Generator().manual_seed(0), **short)
    assert one.shape == (3, 4, 4)
    loss, parts = m.loss(
        P, [T[0], T[1, :2]], generator=torch.Generator().manual_seed(0), return_parts=True
    )
    assert loss.shape == () and set(parts) == {"rotation", "translation", "sdf"}
    total = parts["rotation"] + parts["translation"] + m.config.sdf_weight * parts["sdf"]
    assert torch.allclose(loss.detach(), total)


def test_loss_list_and_masked_tensor_agree() -> None:
    m = _small()
    P, T = _cloud(), _grasps()
    mask = torch.tensor([[True] * 5, [True, True, False, False, False]])
    a = m.loss(P, [T[0], T[1, :2]], generator=torch.Generator().manual_seed(3))
    b = m.loss(P, T, mask=mask, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a, b)


def test_bad_inputs_are_one_line_errors() -> None:
    m = _small()
    P = _cloud()
    with pytest.raises(ValueError, match="num_grasps must be positive"):
        m.sample(P, 0)
    with pytest.raises(ValueError, match="points must have shape"):
        m.sample(torch.zeros(2, 64, 2, dtype=D), 1)
    with pytest.raises(ValueError, match="noisy_steps must be an integer >= 0"):
        m.sample(P, 1, noisy_steps=-1)
    with pytest.raises(ValueError, match="initial must have shape"):
        m.sample(P, 2, initial=torch.eye(4, dtype=D).expand(3, 4, 4))
    with pytest.raises(ValueError, match="grasp sets for 2 point clouds"):
        m.loss(P, [_grasps()[0]])
    with pytest.raises(ValueError, match="unknown SE3DiF config keys"):
        SE3DiFConfig.from_dict({"mlp_depth": 3})
    with pytest.raises(ValueError, match="schedule_base"):
        SE3DiFConfig(schedule_base=1.5)
    with pytest.raises(ValueError, match="skip_layer"):
        SE3DiFConfig(skip_layer=8)


# ---------------------------------------------------------------------------- the score
def test_score_is_minus_the_gradient_of_the_energy() -> None:
    """Central differences of ``E(T exp(h e_i))`` along the six algebra directions (rotation
    in the gripper frame, translation in the cloud frame, scaled units), float64."""
    m = _small()
    P, T = _cloud(), _grasps()
    t = torch.tensor([[0.1, 0.5, 0.9, 0.3, 0.7]] * 2, dtype=D)
    S = m.score(P, T, t)
    s = m.config.position_scale
    R, x = T[..., :3, :3], T[..., :3, 3]
    h = 1e-6
    fd = torch.zeros_like(S)
    for i in range(6):
        e = torch.zeros(6, dtype=D)
        e[i] = h

        def energy(sign: float, e: torch.Tensor = e) -> torch.Tensor:
            Rp = R @ so3_exp((sign * e[:3]).expand(2, 5, 3))
            return m.energy(P, to_homogeneous(Rp, x + sign * e[3:] / s), t)

        fd[..., i] = -(energy(1.0) - energy(-1.0)) / (2 * h)
    assert S.abs().max() > 1e-3  # a non-trivial field
    torch.testing.assert_close(S, fd, rtol=1e-6, atol=1e-8)


def test_the_original_inputs_are_translation_but_not_rotation_invariant() -> None:
    """The default (the original's MLP input: the flattened equivariant latent and raw xyz)
    follows a translated cloud exactly but not a rotated one: a model trained without
    augmentation can depend on the object's orientation, as in the paper's comparison."""
    m = _small()
    assert m.frame is None and not m.config.invariant
    P, T = _cloud(), _grasps()
    c = torch.tensor([0.3, -0.1, 0.5], dtype=D)
    shift = to_homogeneous(torch.eye(3, dtype=D).expand(1, 3, 3)[0], c)
    E = m.energy(P, T, 0.4)
    torch.testing.assert_close(m.energy(P + c, shift @ T, 0.4), E, rtol=1e-10, atol=1e-12)
    Q = random_rotations(dtype=D, generator=torch.Generator().manual_seed(5))
    M = to_homogeneous(Q, c)
    E2 = m.energy(P @ Q.T + c, M @ T, 0.4)
    assert (E2 - E).abs().max() > 1e-3 * E.abs().max(), (E, E2)


def test_energy_invariant_and_score_equivariant_under_rigid_motions() -> None:
    """``invariant=True``: exactly SE(3)-invariant energies and equivariant scores."""
    m = _small(invariant=True)
    P, T = _cloud(), _grasps()
    Q = random_rotations(dtype=D, generator=torch.Generator().manual_seed(5))
    c = torch.tensor([0.3, -0.1, 0.5], dtype=D)
    M = to_homogeneous(Q, c)
    P2 = P @ Q.T + c
    T2 = M @ T
    _, graphs = m.encode(P, return_graphs=True)
    E, S = m.energy(P, T, 0.4), m.score(P, T, 0.4)
    E2, S2 = m.energy(P2, T2, 0.4), m.score(P2, T2, 0.4)
    torch.testing.assert_close(E2, E, rtol=1e-9, atol=1e-11)
    torch.testing.assert_close(S2[..., :3], S[..., :3], rtol=1e-8, atol=1e-10)  # gripper frame
    torch.testing.assert_close(S2[..., 3:], S[..., 3:] @ Q.T, rtol=1e-8, atol=1e-10)
    # Langevin from rotated initial poses with the same draws (one kNN graph): the samples
    # rotate with the cloud
    T0 = _grasps(seed=7)
    kw = dict(noisy_steps=3, clean_steps=2, inner_steps=2, graphs=graphs)
    a = m.sample(P, 5, initial=T0, generator=torch.Generator().manual_seed(4), **kw)
    b = m.sample(P2, 5, initial=M @ T0, generator=torch.Generator().manual_seed(4), **kw)
    torch.testing.assert_close(b, M @ a, rtol=1e-8, atol=1e-10)


def test_loss_vanishes_for_the_exact_score_of_the_perturbation() -> None:
    """With the true score of the perturbation kernel around the clean grasp (``-eps /
    sigma`` in the algebra) in place of the model's, the score-matching terms are zero: the
    noise, the target and the sigma^2 weighting agree. A wrong sign or side would not."""
    m = _small()
    P, T = _cloud(b=1), _grasps(b=1, m=200)
    s = m.config.position_scale
    R1 = T[0, :, :3, :3]
    x1 = (T[0, :, :3, 3] - P[0].mean(0)) * s

    def true_score(cond, R, x, t, create_graph=False):
        sig2 = m.sigma(t).unsqueeze(-1) ** 2  # (M, 1, 1)
        w = so3_log(R1.unsqueeze(1).transpose(-1, -2) @ R)  # (M, 1, 3), gripper frame
        return -torch.cat((w, x - x1.unsqueeze(1)), -1) / sig2

    m._score = true_score
    _, parts = m.loss(P, [T[0]], generator=torch.Generator().manual_seed(0), return_parts=True)
    assert parts["rotation"] < 1e-12 and parts["translation"] < 1e-12
    # and a score of the wrong sign is far off
    m._score = lambda *a, **k: -true_score(*a, **k)
    _, bad = m.loss(P, [T[0]], generator=torch.Generator().manual_seed(0), return_parts=True)
    assert bad["rotation"] > 10.0 and bad["translation"] > 10.0


def test_langevin_with_a_gaussian_score_converges_to_its_mode() -> None:
    """The sampler with the score of a Gaussian at a pose ``T*`` of width ``sigma(phase)``
    (the noised data score of a one-grasp data set) ends at ``T*``: steps along the score,
    composed on the same side as the score is taken."""
    m = _small()
    P = _cloud(b=1)
    s = m.config.position_scale
    Rs = random_rotations(dtype=D, generator=torch.Generator().manual_seed(2))
    xs = torch.tensor([0.05, -0.02, 0.04], dtype=D)  # scaled units, centred

    def gaussian_score(cond, R, x, t, create_graph=False):
        sig2 = m.sigma(t).unsqueeze(-1) ** 2
        w = so3_log(Rs.transpose(-1, -2) @ R)
        return -torch.cat((w, x - xs), -1) / sig2

    m._score = gaussian_score
    out = m.sample(P, 16, generator=torch.Generator().manual_seed(0))[0]
    rot = so3_log(Rs.T @ out[:, :3, :3]).norm(dim=-1)
    pos = ((out[:, :3, 3] - P[0].mean(0)) * s - xs).norm(dim=-1)
    assert rot.max() < 1e-6 and pos.max() < 1e-6
    # the same draws without any step: the initial poses are far from the mode
    start = m.sample(
        P, 16, generator=torch.Generator().manual_seed(0), noisy_steps=0, clean_steps=0
    )[0]
    assert so3_log(Rs.T @ start[:, :3, :3]).norm(dim=-1).min() > 0.1


# ---------------------------------------------------------------------------- sampling
def test_noise_schedule_and_langevin_levels() -> None:
    m = _small()
    c = m.config
    assert float(m.sigma(c.t_min)) == pytest.approx(0.0031623, rel=1e-4)
    assert float(m.sigma(1.0)) == pytest.approx(np.sqrt(0.75 / (2 * np.log(2))), rel=1e-12)
    sig = m.sigma(torch.linspace(c.t_min, 1.0, 50, dtype=D))
    assert torch.all(torch.diff(sig) > 0)
    plan = m.langevin_schedule(c.noisy_steps, c.clean_steps)
    assert len(plan) == 70 + 50 and c.inner_steps == 2
    phases = [p for p, _, _ in plan[:70]]
    assert phases[0] == pytest.approx(1.001) and phases[-1] == pytest.approx(1 / 70 + 1e-3)
    steps = np.array([s for _, s, _ in plan[:70]])
    ref = float(m.sigma(1e-3)) ** 2
    assert np.allclose(steps, [1e-3 * float(m.sigma(p)) ** 2 / ref for p in phases])
    assert np.all(np.diff(steps) < 0) and steps[0] == pytest.approx(0.5416, abs=1e-4)
    assert all(n for _, _, n in plan[:70])
    assert plan[70:] == [(1e-3, 0.003, False)] * 50


def test_bf16_follows_float32() -> None:
    """The bfloat16 MLP: the loss, the score and the samples of float32, to bf16's
    precision, with the same random draws."""
    m = _small(torch.float32, seed=3)
    pts, T = _cloud().float(), _grasps().float()
    g = lambda: torch.Generator().manual_seed(4)  # noqa: E731
    a = m.loss(pts, T, generator=g())
    b = m.loss(pts, T, generator=g(), precision="bf16")
    assert b.dtype == torch.float32 and torch.isclose(a, b, rtol=0.02), (a, b)
    cond32 = m._condition(m._normalise(pts)[0])
    cond16 = m._condition(m._normalise(pts)[0], bf16=True)
    R, x = m._scaled_poses(T, m._normalise(pts)[1], "grasps")
    t = torch.full(R.shape[:2], 0.3)
    s32, s16 = m._score(cond32, R, x, t), m._score(cond16, R, x, t)
    assert torch.nn.functional.cosine_similarity(s32.flatten(), s16.flatten(), dim=0) > 0.99
    kw = dict(noisy_steps=4, clean_steps=2, inner_steps=1)
    o32 = m.sample(pts, 3, generator=g(), **kw)
    o16 = m.sample(pts, 3, generator=g(), precision="bf16", **kw)
    assert o16.dtype == torch.float32 and (o32 - o16).abs().max() < 0.02


def test_bad_precision_is_a_one_line_error() -> None:
    m = _small(torch.float32)
    pts, T = _cloud().float(), _grasps().float()
    with pytest.raises(ValueError, match=r"^precision must be one of \('full', 'bf16'\)"):
        m.loss(pts, T, precision="half")
    with pytest.raises(ValueError, match="precision must be one of"):
        m.sample(pts, 2, precision="fp8")
    with pytest.raises(ValueError, match="precision must be one of"):  # EquiGraspFlow's own
        m.loss(pts, T, precision="fast32")
    with pytest.raises(ValueError, match="precision='bf16' needs a float32 model"):
        _small().sample(_cloud(), 2, precision="bf16")


def test_sampling_is_deterministic_for_a_fixed_generator() -> None:
    m = _small(torch.float32)
    P = _cloud().float()
    kw = dict(noisy_steps=3, clean_steps=2, inner_steps=2)
    a = m.sample(P, 4, generator=torch.Generator().manual_seed(11), **kw)
    b = m.sample(P, 4, generator=torch.Generator().manual_seed(11), **kw)
    c = m.sample(P, 4, generator=torch.Generator().manual_seed(12), **kw)
    assert torch.equal(a, b)
    assert not torch.allclose(a, c)
    # chunking the grasps changes nothing
    d = m.sample(P, 4, generator=torch.Generator().manual_seed(11), chunk=3, **kw)
    torch.testing.assert_close(d, a, rtol=1e-5, atol=1e-6)
    # the flow model's options are accepted and ignored
    e = m.sample(
        P,
        4,
        generator=torch.Generator().manual_seed(11),
        steps=20,
        guidance=2.0,
        solver="rkmk4",
        **kw,
    )
    assert torch.equal(e, a)


# ---------------------------------------------------------------------------- persistence
@pytest.mark.parametrize("invariant", [False, True])
def test_save_load_round_trip(tmp_path: Path, invariant: bool) -> None:
    m = _small(torch.float32, invariant=invariant)
    P, T = _cloud().float(), _grasps().float()
    m.save_pretrained(tmp_path / "m", metadata={"step": 3})
    cfg = json.loads((tmp_path / "m" / "config.json").read_text())
    assert cfg["format"] == "equigrasp-baseline-v1" and cfg["model_type"] == "se3dif"
    assert cfg["metadata"] == {"step": 3} and cfg["config"] == m.config.to_dict()
    for loaded in (SE3DiF.from_pretrained(tmp_path / "m"), load_model(tmp_path / "m")):
        assert isinstance(loaded, SE3DiF) and loaded.config == m.config
        assert torch.equal(loaded.energy(P, T, 0.3), m.energy(P, T, 0.3))
        kw = dict(noisy_steps=2, clean_steps=2, inner_steps=1)
        a = m.sample(P, 3, generator=torch.Generator().manual_seed(0), **kw)
        b = loaded.sample(P, 3, generator=torch.Generator().manual_seed(0), **kw)
        assert torch.equal(a, b)
    # a folder saved before the invariant switch existed: its weights say which it is
    del cfg["config"]["invariant"]
    (tmp_path / "m" / "config.json").write_text(json.dumps(cfg))
    assert SE3DiF.from_pretrained(tmp_path / "m").config.invariant is invariant
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "config.json").write_text(json.dumps({"format": "x"}))
    (tmp_path / "bad" / "model.safetensors").write_bytes(b"")
    with pytest.raises(ValueError, match="not an SE\\(3\\)-DiF config"):
        SE3DiF.from_pretrained(tmp_path / "bad")


@pytest.mark.parametrize(("invariant", "total"), [(False, 2_437_153), (True, 2_437_416)])
def test_full_size_parameter_count_and_checkpoint_size(
    tmp_path: Path, invariant: bool, total: int
) -> None:
    m = SE3DiF(invariant=invariant)
    c = m.config
    w = 4 if invariant else 3  # numbers per query point: [F p, |p|^2] or xyz
    h, C = c.encoder_hidden, c.latent_channels
    edge = 2 * h * 3
    block = (1 * 2 * h + 2 * h * h) + (1 * h + h * h) + 2 * h * h  # act_0, fc_0, act_1, fc_1, skip
    encoder = edge + h * 2 * h + c.encoder_blocks * block + h * h + h * C
    d_in = 3 * C + c.time_channels + w
    outs = [512, 512, 512, 512 - d_in, 512, 512, 512, 512]  # layer 4 also gets the input
    ins = [d_in, 512, 512, 512, 512, 512, 512, 512]
    mlp = sum(i * o + o for i, o in zip(ins, outs, strict=True))
    rest = (
        (3 * C if invariant else 0)  # frame
        + c.time_channels * c.time_channels
        + c.time_channels  # time embedding
        + w * c.time_channels
        + c.time_channels  # point embedding
        + 512 * 7
        + 7  # per-point outputs
        + 30 * 7 * 512
        + 512
        + 2 * 512
        + 512
        + 1  # energy head
    )
    expected = encoder + mlp + rest
    assert expected == total
    assert sum(p.numel() for p in m.parameters()) == expected
    m.save_pretrained(tmp_path / "full")
    assert (tmp_path / "full" / "model.safetensors").stat().st_size <= 10_000_000


# ---------------------------------------------------------------------------- configs
@pytest.mark.parametrize("name", ["se3dif_so3", "se3dif_none"])
def test_configs_build_the_baseline(name: str) -> None:
    from equigrasp.config import DEFAULTS, merge, validate

    raw = yaml.safe_load((CONFIGS / f"{name}.yaml").read_text())
    cfg = merge(DEFAULTS, raw)
    validate(cfg, sections=["name", "seed", "data", "train", "val"])
    assert cfg["data"]["augmentation"] == name.split("_")[1]
    torch.manual_seed(0)
    model = build_model(cfg["model"])
    assert isinstance(model, SE3DiF) and model.config == SE3DiFConfig()


# ---------------------------------------------------------------------------- learning
@pytest.fixture(scope="module")
def mug():
    from equigrasp.data.benchmark import load_benchmark
    from equigrasp.data.sources import benchmark_root

    recs = load_benchmark(benchmark_root(None), splits=("train",), categories=("mug",))
    return recs["train"][:2]


def _learn(
    records,
    steps: int,
    n_points: int = 128,
    batch: int = 32,
    lr: float = 5e-3,
    precision: str = "full",
):
    """Train a small model on ``records`` (fixed poses); return the held-out loss and the
    EMD of a short sampler, before and after."""
    from equigrasp.data.pointcloud import sample_surface
    from equigrasp.metrics import emd

    clouds = [
        torch.tensor(sample_surface(r.mesh, n_points, i), dtype=torch.float32)
        for i, r in enumerate(records)
    ]
    grasps = [torch.tensor(r.grasps, dtype=torch.float32) for r in records]
    torch.manual_seed(0)
    m = SE3DiF(**SMALL)
    opt = torch.optim.Adam(m.parameters(), lr=lr)

    def measure() -> tuple[float, float]:
        losses, emds = [], []
        for i, (P, G) in enumerate(zip(clouds, grasps, strict=True)):
            g = torch.Generator().manual_seed(100 + i)
            losses.append(float(m.loss(P[None], [G[:256]], generator=g).detach()))
            out = m.sample(
                P,
                64,
                generator=torch.Generator().manual_seed(200 + i),
                noisy_steps=20,
                clean_steps=10,
                inner_steps=1,
            )
            emds.append(emd(out, G, seed=records[i].name))
        return float(np.mean(losses)), float(np.mean(emds))

    before = measure()
    g = torch.Generator().manual_seed(1)
    for step in range(steps):
        j = step % len(records)
        idx = torch.randint(len(grasps[j]), (batch,), generator=g)
        loss = m.loss(clouds[j][None], [grasps[j][idx]], generator=g, precision=precision)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return before, measure()


def test_learning_lowers_loss_and_emd(mug) -> None:
    """One mug, 400 steps (about 15 s of one CPU core): the held-out loss and the EMD of a
    short sampler (20 + 10 levels, one inner step) fall well below the untrained model's
    (recorded: loss 6.0 -> 3.3, EMD 1.16 -> 0.61, the EMD of ground-truth grasps to the
    ground truth at this set size being 0.57)."""
    (loss0, emd0), (loss1, emd1) = _learn(mug[:1], steps=400)
    assert loss1 < 0.7 * loss0
    assert emd1 < 0.65 * emd0


def test_learning_in_bf16_lowers_loss_and_emd(mug) -> None:
    """The same run with the bfloat16 MLP in training (measured in float32)."""
    (loss0, emd0), (loss1, emd1) = _learn(mug[:1], steps=400, precision="bf16")
    assert loss1 < 0.7 * loss0
    assert emd1 < 0.65 * emd0


@pytest.mark.slow
def test_learning_two_objects_reaches_near_the_emd_floor(mug) -> None:
    from equigrasp.metrics import emd

    (loss0, emd0), (loss1, emd1) = _learn(mug, steps=1200)
    g = torch.Generator().manual_seed(0)
    floor = np.mean(
        [
            emd(
                torch.tensor(r.grasps)[torch.randperm(len(r.grasps), generator=g)[:64]],
                r.grasps,
                seed=r.name,
            )
            for r in mug
        ]
    )
    assert loss1 < 0.7 * loss0
    assert emd1 < 0.6 * emd0
    assert emd1 < 1.25 * floor
