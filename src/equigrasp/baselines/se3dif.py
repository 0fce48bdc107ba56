"""PoiNt-SE(3)-DiF: SE(3)-DiffusionFields (Urain et al., ICRA 2023) on point clouds.

A grasp-pose energy ``E(T | P, t)`` learned by denoising score matching on SE(3) and
sampled with annealed Langevin dynamics. The model, in the order of the computation:

1. **Point encoder** (Vector Neurons, k = 20). The edge features of a kNN graph on the
   centred, scaled cloud, ``[x_j - x_i, x_i, x_i x x_j]`` (three vector channels; the cross
   product keeps the encoder from being an odd function of the cloud), go through a
   VN-Linear + VN-ReLU and a mean over the neighbours, then a VN ResNet PointNet (residual
   VN blocks, each followed by concatenation with the mean over points), mean pooling and a
   last VN layer to the latent code ``Z (C, 3)`` (``C = 44``, 132 numbers as in the
   original).
2. **Gripper points.** 30 fixed points spread by arc length along the Panda "fork" (stem,
   bar between the finger bases, two fingers; :func:`gripper_points`), moved by the pose
   ``T`` and scaled like the cloud (positions centred on the cloud mean, times 8).
3. **Point features.** As the original (the default, ``invariant=False``): the MLP's input
   is the flattened equivariant latent ``Z`` (132 numbers), a point embedding of the query
   point's xyz ``p`` (centred, scaled) plus a time embedding (Gaussian Fourier features of
   the diffusion time), and ``p`` itself; so the energy is not rotation invariant, and a
   model trained without augmentation depends on the object's orientation, as in the
   paper's comparison. With ``invariant=True`` (not in the original), a VN-Linear maps
   ``Z`` to a frame ``F (3, 3)`` (three equivariant vectors), the latent enters as ``Z F^T``
   (132 invariants) and a point as ``[F p, |p|^2]``: then ``E(Q T | Q P) = E(T | P)`` for
   any rigid motion ``Q``. Either way the MLP is DeepSDF-style (8 x 512, ReLU, the input
   concatenated again before layer 4, tanh output of 7 channels per point).
4. **Heads.** Channel 0 of a point's output is its signed distance estimate (the auxiliary
   SDF loss); the 30 x 7 outputs of a grasp, flattened in point order, go through
   ``Linear -> LayerNorm -> ReLU -> Linear`` to one energy (as in the original).

**Poses and the score.** A pose is ``(R, x)`` with the group law of SO(3) x R^3 (the
original's): perturbations act as ``T exp(d) = (R exp(d_w), x + d_x)`` with ``d_w`` in the
gripper frame and ``d_x`` in the cloud frame (scaled units). The model's score is
``s(T) = -grad_d E(T exp(d)) |_{d=0}`` (``torch.autograd.grad``; with ``create_graph`` in
training); with ``invariant=True`` it is equivariant: ``s_w`` invariant, ``s_x`` rotating
with the cloud.

**Training** (denoising score matching). ``t ~ U(1e-5, 1)`` and the original's noise scale
``sigma(t) = sqrt((b^(2t) - 1) / (2 ln b))``, ``b = 0.5`` (``sigma`` from 0.0032 to 0.74);
``eps ~ N(0, I_6)``; the noisy pose ``T exp(sigma eps)``; the target score ``-eps / sigma``
(exact for the Gaussian in exponential coordinates, whose right Jacobian leaves the
rotation vector itself unchanged). The loss is ``sigma^2 |s - (-eps / sigma)|^2 =
|sigma s + eps|^2`` (the usual ``sigma^2`` weighting), its rotation and translation halves
reported apart, plus ``sdf_weight`` times the SDF loss: at query points around the cloud
(half near its points, half uniform in its enlarged bounding box) the clipped L1 error of
the SDF channel against the distance to the nearest cloud point (unsigned: a cloud has no
inside), clipped at 0.6 scaled units as in the original.

**Sampling** (the original's annealed Langevin dynamics, ``2 x (70 + 50)`` score
evaluations). From uniform rotations and Gaussian positions around the centroid (identity
covariance in scaled units), 70 noisy levels ``phase_i = (70 - i) / 70 + 1e-3`` with step
``c_i = alpha sigma(phase_i)^2 / sigma(1e-3)^2`` (``alpha = 1e-3``) and then 50 noise-free
steps at ``phase = 1e-3`` with ``c = 0.003``, each level 2 inner steps
``d = c / 2 s(T) + sqrt(c) 0.5 xi`` (no ``xi`` in the noise-free steps),
``T <- T exp(d)``. The translation part of ``xi ~ N(0, I_6)`` is drawn in the gripper
frame (the same isotropic law), so that for fixed draws ``sample(Q P, initial=Q T0) =
Q sample(P, initial=T0)`` exactly for any rigid motion ``Q`` (up to kNN ties).

Not kept from the original: dropout and weight normalisation of the MLP (the loss is a
deterministic function of the generator), the L1 score loss (replaced by the weighted
squared error above).
"""

from __future__ import annotations

import contextlib
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

from equigrasp._io import atomic_write
from equigrasp.core import fast
from equigrasp.core.flow import sample_prior
from equigrasp.core.lie import from_homogeneous, randn, so3_exp, to_homogeneous
from equigrasp.core.vn import VNLinear, VNLinearLeakyReLU, knn, vn_leaky_relu
from equigrasp.gripper import FINGER_BOX, PALM_BOX

__all__ = ["PRECISIONS", "SE3DiF", "SE3DiFConfig", "gripper_points"]

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
FORMAT = "equigrasp-baseline-v1"
MODEL_TYPE = "se3dif"


# ---------------------------------------------------------------------------- gripper points
def gripper_points(n: int = 30) -> np.ndarray:
    """``n`` fixed points on the Panda gripper's fork, metres, gripper frame: ``(n, 3)``.

    The fork is four segments in the x-z plane (the drawing of
    :func:`equigrasp.gripper.gripper_marker`): the stem from the hand base to the palm
    top, the bar between the finger bases, and the two fingers to their tips (finger x at
    the centre of the open finger box). Each finger gets ``round(n / 5)`` points, the bar
    ``round(2 n / 5)`` and the stem the rest (30: 6, 12, 6 + 6), at the midpoints of equal
    parts of their segments, so the set is symmetric under ``x -> -x``. Order: stem (up),
    bar (-x to +x), +x finger, -x finger (each towards the tip).
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 5:
        raise ValueError(f"gripper points: need an integer n >= 5, got {n!r}")
    xf = (FINGER_BOX.lo[0] + FINGER_BOX.hi[0]) / 2.0
    zp, zt = PALM_BOX.hi[2], FINGER_BOX.hi[2]
    f, b = round(n / 5), round(2 * n / 5)
    segs = [
        ((0.0, 0.0, 0.0), (0.0, 0.0, zp), n - 2 * f - b),
        ((-xf, 0.0, zp), (xf, 0.0, zp), b),
        ((xf, 0.0, zp), (xf, 0.0, zt), f),
        ((-xf, 0.0, zp), (-xf, 0.0, zt), f),
    ]
    out = []
    for a, e, m in segs:
        u = (np.arange(m) + 0.5) / m
        out.append(np.asarray(a) + u[:, None] * (np.asarray(e) - np.asarray(a)))
    return np.concatenate(out, 0)


# ---------------------------------------------------------------------------- config
@dataclass
class SE3DiFConfig:
    """Architecture, training and sampling constants; defaults follow the original.

    Attributes:
        k: neighbours of the encoder's kNN graph.
        encoder_hidden: VN channels ``H`` of the edge layer and the residual blocks' outputs
            (their inputs have ``2 H``).
        encoder_blocks: residual VN blocks.
        latent_channels: channels ``C`` of the latent code ``Z (C, 3)``.
        time_channels: width of the time embedding and of the point embedding.
        mlp_width: width of the DeepSDF-style MLP's hidden layers.
        mlp_layers: hidden layers of the MLP.
        skip_layer: hidden layer whose input is concatenated with the MLP's input.
        point_channels: outputs per gripper point (channel 0 is the SDF).
        energy_hidden: hidden width of the energy head.
        num_gripper_points: points on the gripper (:func:`gripper_points`).
        position_scale: positions are multiplied by this inside the model.
        fourier_scale: standard deviation of the Gaussian Fourier time frequencies.
        schedule_base: ``b`` of ``sigma(t) = sqrt((b^(2t) - 1) / (2 ln b))``.
        t_min: smallest training time (``sigma(t_min) = 0.0032`` at the defaults).
        sdf_weight: weight of the SDF loss.
        sdf_points: SDF query points per cloud in training.
        sdf_clip: distances above this (scaled units) are clipped in the SDF loss.
        sdf_near_std: std (scaled units) of the query offsets around cloud points.
        sdf_margin: margin (scaled units) of the box of the uniform query points.
        noisy_steps: annealed Langevin levels with noise.
        clean_steps: noise-free Langevin steps at the end.
        inner_steps: Langevin steps per level.
        step_alpha: ``alpha`` of the step size ``alpha sigma_i^2 / sigma(phase_eps)^2``.
        noise_std: factor of the Langevin noise.
        clean_step: step size of the noise-free steps.
        phase_eps: the smallest phase of the sampler.
        slope: VN-LeakyReLU negative slope of the encoder (0: VN-ReLU, as the original).
        eps: VN-LeakyReLU denominator epsilon.
        invariant: ``False`` (the original): the MLP sees the flattened equivariant latent
            ``Z`` and each query point's raw (centred, scaled) xyz, so the energy is not
            rotation invariant and a model trained without augmentation depends on the
            object's orientation. ``True`` (not in the original): the invariant inputs
            ``Z F^T`` and ``[F p, |p|^2]`` of a learned equivariant frame ``F``, so that
            ``E(Q T | Q P) = E(T | P)`` exactly.
    """

    k: int = 20
    encoder_hidden: int = 128
    encoder_blocks: int = 5
    latent_channels: int = 44
    time_channels: int = 132
    mlp_width: int = 512
    mlp_layers: int = 8
    skip_layer: int = 4
    point_channels: int = 7
    energy_hidden: int = 512
    num_gripper_points: int = 30
    position_scale: float = 8.0
    fourier_scale: float = 30.0
    schedule_base: float = 0.5
    t_min: float = 1e-5
    sdf_weight: float = 1.0
    sdf_points: int = 256
    sdf_clip: float = 0.6
    sdf_near_std: float = 0.1
    sdf_margin: float = 0.5
    noisy_steps: int = 70
    clean_steps: int = 50
    inner_steps: int = 2
    step_alpha: float = 1e-3
    noise_std: float = 0.5
    clean_step: float = 0.003
    phase_eps: float = 1e-3
    slope: float = 0.0
    eps: float = 1e-6
    invariant: bool = False

    def __post_init__(self) -> None:
        positive_int = (
            "k",
            "encoder_hidden",
            "encoder_blocks",
            "latent_channels",
            "time_channels",
            "mlp_width",
            "mlp_layers",
            "point_channels",
            "energy_hidden",
            "sdf_points",
            "inner_steps",
        )
        for name in positive_int:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise ValueError(f"se3dif config: {name} must be an integer >= 1, got {v!r}")
        for name in ("noisy_steps", "clean_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 0:
                raise ValueError(f"se3dif config: {name} must be an integer >= 0, got {v!r}")
        n = self.num_gripper_points
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 5:
            raise ValueError(f"se3dif config: num_gripper_points must be >= 5, got {n!r}")
        if not (isinstance(self.skip_layer, int) and 0 <= self.skip_layer < self.mlp_layers):
            raise ValueError(
                f"se3dif config: skip_layer must be in [0, mlp_layers - 1 = "
                f"{self.mlp_layers - 1}] (0: no skip), got {self.skip_layer!r}"
            )
        if self.skip_layer and self.mlp_width <= self._input_width():
            raise ValueError(
                f"se3dif config: mlp_width ({self.mlp_width}) must exceed the MLP input "
                f"width ({self._input_width()}) for the skip connection"
            )
        for name in (
            "position_scale",
            "fourier_scale",
            "t_min",
            "sdf_clip",
            "sdf_near_std",
            "step_alpha",
            "clean_step",
            "phase_eps",
            "eps",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"se3dif config: {name} must be a positive number, got {v!r}")
        for name in ("sdf_weight", "sdf_margin", "noise_std", "slope"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"se3dif config: {name} must be a number >= 0, got {v!r}")
        if not (0.0 < self.schedule_base < 1.0):
            raise ValueError(
                f"se3dif config: schedule_base must be in (0, 1), got {self.schedule_base!r}"
            )
        if not self.t_min < 1.0:
            raise ValueError(f"se3dif config: t_min must be < 1, got {self.t_min!r}")
        if self.slope >= 1.0:
            raise ValueError(f"se3dif config: slope must be < 1, got {self.slope!r}")
        if not isinstance(self.invariant, bool):
            raise ValueError(
                f"se3dif config: invariant must be true or false, got {self.invariant!r}"
            )

    def _point_width(self) -> int:
        """Numbers per query point: ``[F p, |p|^2]`` (invariant) or its xyz."""
        return 4 if self.invariant else 3

    def _input_width(self) -> int:
        return 3 * self.latent_channels + self.time_channels + self._point_width()

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SE3DiFConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error."""
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown SE3DiF config keys: {sorted(unknown)}")
        return cls(**d)


# ---------------------------------------------------------------------------- layers
class VNReLU(nn.Module):
    """VN-LeakyReLU with learned directions: ``(..., 3, C) -> (..., 3, C)``.

    ``shared=True``: one direction for all channels (a ``(1, C)`` map), else one per channel.
    """

    def __init__(
        self, channels: int, slope: float = 0.0, eps: float = 1e-6, shared: bool = False
    ) -> None:
        super().__init__()
        self.direction = VNLinear(channels, 1 if shared else channels)
        self.slope = slope
        self.eps = eps

    def forward(self, x: Tensor) -> Tensor:
        """``x (..., 3, C) -> (..., 3, C)``."""
        return vn_leaky_relu(x, self.direction(x), self.slope, self.eps)


class VNResBlock(nn.Module):
    """Residual VN block ``x -> S x + W_1 act(W_0 act(x))``.

    ``(..., 3, C_in) -> (..., 3, C_out)``; ``act`` is VN-ReLU with one shared direction
    (the original has one per channel: shared directions keep the full-size model under
    10 MB with the original's widths).
    """

    def __init__(self, c_in: int, c_out: int, slope: float, eps: float) -> None:
        super().__init__()
        hidden = min(c_in, c_out)
        self.act_0 = VNReLU(c_in, slope, eps, shared=True)
        self.fc_0 = VNLinear(c_in, hidden)
        self.act_1 = VNReLU(hidden, slope, eps, shared=True)
        self.fc_1 = VNLinear(hidden, c_out)
        self.shortcut = VNLinear(c_in, c_out)

    def forward(self, x: Tensor) -> Tensor:
        """``x (..., 3, C_in) -> (..., 3, C_out)``."""
        return self.shortcut(x) + self.fc_1(self.act_1(self.fc_0(self.act_0(x))))


class VNPointEncoder(nn.Module):
    """VN ResNet PointNet on kNN edge features: ``points (B, N, 3) -> Z (B, 3, C)``.

    Edge features ``[x_j - x_i, x_i, x_i x x_j]`` over the ``k`` nearest neighbours
    (self included), VN-Linear + VN-ReLU to ``H`` channels and the mean over neighbours,
    a VN-Linear to ``2 H``, ``encoder_blocks`` residual blocks to ``H`` channels (each but the last
    followed by concatenation with its mean over points), mean pooling, VN-ReLU and a
    VN-Linear to ``C`` channels.
    """

    def __init__(self, cfg: SE3DiFConfig) -> None:
        super().__init__()
        h = cfg.encoder_hidden
        self.k = cfg.k
        self.edge = VNLinearLeakyReLU(3, h, shared=False, slope=cfg.slope, eps=cfg.eps)
        self.fc_pos = VNLinear(h, 2 * h)
        self.blocks = nn.ModuleList(
            VNResBlock(2 * h, h, cfg.slope, cfg.eps) for _ in range(cfg.encoder_blocks)
        )
        self.act_out = VNReLU(h, cfg.slope, cfg.eps)
        self.fc_out = VNLinear(h, cfg.latent_channels)

    def graph(self, points: Tensor) -> Tensor:
        """kNN indices ``(B, N, k)`` of ``points (B, N, 3)``."""
        with torch.no_grad():
            return knn(points.detach(), self.k)

    def forward(self, points: Tensor, idx: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """``points (B, N, 3)`` centred and scaled; optional graph ``idx (B, N, k)``.

        Returns ``Z (B, 3, C)`` and the graph used.
        """
        B, N, _ = points.shape
        if idx is None:
            idx = self.graph(points)
        k = idx.shape[-1]
        nb = points.gather(1, idx.reshape(B, N * k, 1).expand(-1, -1, 3)).view(B, N, k, 3)
        xi = points.unsqueeze(2).expand_as(nb)
        feat = torch.stack((nb - xi, xi, torch.cross(xi, nb, dim=-1)), -1)  # (B, N, k, 3, 3)
        net = self.edge(feat).mean(2)  # (B, N, 3, H)
        net = self.fc_pos(net)
        for i, block in enumerate(self.blocks):
            net = block(net)
            if i < len(self.blocks) - 1:
                net = torch.cat((net, net.mean(1, keepdim=True).expand_as(net)), -1)
        net = net.mean(1)  # (B, 3, H)
        return self.fc_out(self.act_out(net)), idx


class FourierTime(nn.Module):
    """Gaussian random Fourier features of the time: ``t (...) -> (..., D)`` (fixed)."""

    def __init__(self, dim: int, scale: float) -> None:
        super().__init__()
        self.register_buffer("freq", torch.randn(dim // 2) * scale)
        self.dim = dim

    def forward(self, t: Tensor) -> Tensor:
        """``t (...)`` -> ``(..., D)``: ``[sin(2 pi w t), cos(2 pi w t)]`` (zero-padded)."""
        a = (2.0 * math.pi) * t.unsqueeze(-1) * self.freq
        out = torch.cat((torch.sin(a), torch.cos(a)), -1)
        if out.shape[-1] < self.dim:
            out = torch.nn.functional.pad(out, (0, self.dim - out.shape[-1]))
        return out


#: ``precision`` values (:data:`equigrasp.core.fast.PRECISIONS` but ``fast32``, which is
#: EquiGraspFlow's own kernels): ``full`` (the parameters'
#: dtype throughout, the reference) or ``bf16`` (the point-feature MLP, 8 x 512 on every
#: gripper point, under bfloat16 autocast; the encoder, the frame, the score's Lie-group
#: bookkeeping and the losses stay float32).
PRECISIONS = ("full", "bf16")


@dataclass
class _Condition:
    """Per-cloud quantities: ``frame (B, 3, 3)`` (columns: the three equivariant frame
    vectors; ``None`` for the original's non-invariant inputs), ``latent (B, 3C)`` (the
    invariant ``Z F^T``, or the flattened ``Z``); ``bf16``: run the point-feature MLP in
    bfloat16."""

    frame: Tensor | None
    latent: Tensor
    bf16: bool = False

    def index(self, rows: Tensor) -> _Condition:
        """The condition of cloud ``rows[i]`` in row ``i``: ``rows (M,)`` -> batch ``M``."""
        frame = None if self.frame is None else self.frame[rows]
        return _Condition(frame, self.latent[rows], self.bf16)


def _as_tensor(x: Any, name: str, dtype: torch.dtype, device: torch.device) -> Tensor:
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(x)
    if not isinstance(x, Tensor):
        raise ValueError(f"{name} must be a torch.Tensor or numpy array, got {type(x).__name__}")
    if not (x.is_floating_point() or x.dtype in (torch.int32, torch.int64)):
        raise ValueError(f"{name} must be a real floating-point array, got {x.dtype}")
    x = x.to(device=device, dtype=dtype)
    if not torch.isfinite(x).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return x


# ---------------------------------------------------------------------------- model
class SE3DiF(nn.Module):
    """PoiNt-SE(3)-DiF grasp energy conditioned on a point cloud (module docstring).

    Example::

        model = SE3DiF()                                  # or SE3DiF.from_pretrained(d)
        loss = model.loss(points, [grasps_0, grasps_1])   # points (2, 1024, 3) metres
        poses = model.sample(points, num_grasps=100)      # (2, 100, 4, 4) metres
    """

    def __init__(self, config: SE3DiFConfig | None = None, **overrides: Any) -> None:
        super().__init__()
        if config is None:
            config = SE3DiFConfig(**overrides)
        elif overrides:
            config = SE3DiFConfig(**{**config.to_dict(), **overrides})
        self.config = c = config
        self.encoder = VNPointEncoder(c)
        #: the equivariant frame ``F`` of the invariant inputs (``None`` for the original's)
        self.frame = VNLinear(c.latent_channels, 3) if c.invariant else None
        self.time_embed = nn.Sequential(
            FourierTime(c.time_channels, c.fourier_scale),
            nn.Linear(c.time_channels, c.time_channels),
            nn.SiLU(),
        )
        self.point_embed = nn.Sequential(nn.Linear(c._point_width(), c.time_channels), nn.SiLU())
        d_in = c._input_width()
        layers = []
        width = d_in
        for i in range(c.mlp_layers):
            out = c.mlp_width - d_in if (c.skip_layer and i + 1 == c.skip_layer) else c.mlp_width
            layers.append(nn.Linear(width, out))
            width = out + d_in if (c.skip_layer and i + 1 == c.skip_layer) else out
        self.mlp = nn.ModuleList(layers)
        self.mlp_out = nn.Linear(width, c.point_channels)
        self.energy_head = nn.Sequential(
            nn.Linear(c.num_gripper_points * c.point_channels, c.energy_hidden),
            nn.LayerNorm(c.energy_hidden),
            nn.ReLU(),
            nn.Linear(c.energy_hidden, 1),
        )
        g = torch.as_tensor(gripper_points(c.num_gripper_points), dtype=torch.float32)
        self.register_buffer("gripper", g * c.position_scale, persistent=False)

    # ------------------------------------------------------------------ helpers
    @property
    def _ref(self) -> Tensor:
        return self.mlp_out.weight

    def sigma(self, t: Tensor | float) -> Tensor:
        """Noise scale ``sigma(t) = sqrt((b^(2t) - 1) / (2 ln b))`` (scaled units)."""
        t = torch.as_tensor(t, dtype=self._ref.dtype, device=self._ref.device)
        lb = math.log(self.config.schedule_base)
        return torch.sqrt(torch.expm1(2.0 * t * lb) / (2.0 * lb))

    def _points(self, points: Any) -> tuple[Tensor, bool]:
        """Validate a cloud ``(N, 3)`` or ``(B, N, 3)``; returns ``(B, N, 3)`` and batched."""
        p = _as_tensor(points, "points", self._ref.dtype, self._ref.device)
        batched = p.dim() == 3
        if p.dim() == 2:
            p = p.unsqueeze(0)
        if p.dim() != 3 or p.shape[-1] != 3:
            raise ValueError(f"points must have shape (N, 3) or (B, N, 3), got {tuple(p.shape)}")
        if p.shape[0] == 0:
            raise ValueError("points has an empty batch")
        if p.shape[1] < self.config.k:
            raise ValueError(
                f"points has {p.shape[1]} points per cloud; the kNN graph (k = "
                f"{self.config.k}) needs at least {self.config.k}"
            )
        return p, batched

    def _normalise(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """``points (B, N, 3)`` metres -> centred, scaled cloud and its mean ``(B, 3)``."""
        mu = points.mean(1)
        return (points - mu.unsqueeze(1)) * self.config.position_scale, mu

    def _condition(
        self, scaled: Tensor, graph: Tensor | None = None, bf16: bool = False
    ) -> _Condition:
        z, _ = self.encoder(scaled, graph)  # (B, 3, C)
        if self.frame is None:  # the original: the equivariant code itself, (B, C, 3) flat
            return _Condition(None, z.transpose(-1, -2).flatten(1), bf16)
        frame = self.frame(z)  # (B, 3, 3)
        latent = (z.transpose(-1, -2) @ frame).flatten(1)  # (B, 3C) invariants <z_c, f_a>
        return _Condition(frame, latent, bf16)

    def _point_features(self, cond: _Condition, q: Tensor, t: Tensor) -> Tensor:
        """Per-point outputs ``(B, M, P, point_channels)`` for query points ``q (B, M, P, 3)``
        (scaled, centred) at times ``t (B, M)`` (or ``(B, M, P)``)."""
        B, M, P, _ = q.shape
        if cond.frame is None:  # the original: the point's xyz
            inp = q
        else:
            local = q @ cond.frame.view(B, 1, 3, 3)  # (B, M, P, 3): <f_a, p>
            inp = torch.cat((local, (q * q).sum(-1, keepdim=True)), -1)
        temb = self.time_embed(t)
        if temb.dim() == 3:
            temb = temb.unsqueeze(2)
        xyz = self.point_embed(inp) + temb
        lat = cond.latent.view(B, 1, 1, -1).expand(B, M, P, -1)
        x0 = torch.cat((lat, xyz, inp), -1)
        skip = self.config.skip_layer
        bf16: contextlib.AbstractContextManager[Any] = (
            torch.autocast(x0.device.type, dtype=torch.bfloat16)
            if cond.bf16
            else contextlib.nullcontext()
        )
        with bf16:
            if cond.bf16:
                x0 = x0.to(torch.bfloat16)
            h = x0
            for i, layer in enumerate(self.mlp):
                if skip and i == skip:
                    h = torch.cat((h, x0), -1)
                h = torch.relu(layer(h))
            out = self.mlp_out(h)
        return torch.tanh(out.to(q.dtype))

    def _energy(
        self, cond: _Condition, R: Tensor, x: Tensor, t: Tensor, d: Tensor | None = None
    ) -> Tensor:
        """Energy ``(B, M)`` of poses ``R (B, M, 3, 3)``, ``x (B, M, 3)`` (scaled) at times
        ``t (B, M)``; ``d (B, M, 6)``: a first-order perturbation ``T exp(d)`` (rotation
        part in the gripper frame), exact in value and first derivative at ``d = 0``."""
        g = self.gripper.to(R.dtype)
        if d is None:
            body = g.expand(*R.shape[:2], -1, -1)
        else:
            dw = d[..., None, :3].expand(*R.shape[:2], g.shape[0], 3)
            body = g + torch.cross(dw, g.expand_as(dw), dim=-1)
        q = body @ R.transpose(-1, -2) + x.unsqueeze(-2)
        if d is not None:
            q = q + d[..., None, 3:]
        psi = self._point_features(cond, q, t)
        return self.energy_head(psi.flatten(-2)).squeeze(-1)

    def _score(
        self, cond: _Condition, R: Tensor, x: Tensor, t: Tensor, create_graph: bool = False
    ) -> Tensor:
        """Score ``-grad_d E(T exp(d))`` at ``d = 0``: ``(B, M, 6)`` = ``[s_w (gripper
        frame), s_x (cloud frame)]``, scaled units."""
        with torch.enable_grad():
            d = R.new_zeros(*R.shape[:2], 6).requires_grad_(True)
            e = self._energy(cond, R, x, t, d)
            (grad,) = torch.autograd.grad(e.sum(), d, create_graph=create_graph)
        return -grad

    def _scaled_poses(self, grasps: Any, mu: Tensor, name: str) -> tuple[Tensor, Tensor]:
        """``grasps (B, M, 4, 4)`` metres -> ``R``, scaled centred ``x``."""
        T = _as_tensor(grasps, name, self._ref.dtype, self._ref.device)
        if T.dim() == 3:
            T = T.unsqueeze(0)
        if T.dim() != 4 or T.shape[0] != mu.shape[0] or T.shape[-2:] != (4, 4):
            raise ValueError(
                f"{name} must have shape ({mu.shape[0]}, M, 4, 4) or (M, 4, 4), got "
                f"{tuple(T.shape)}"
            )
        R, x = from_homogeneous(T)
        return R, (x - mu.unsqueeze(1)) * self.config.position_scale

    def _time(self, t: Any, shape: tuple[int, int]) -> Tensor:
        t = torch.as_tensor(t, dtype=self._ref.dtype, device=self._ref.device)
        return t.expand(shape) if t.dim() < 2 else t

    def langevin_schedule(
        self, noisy_steps: int, clean_steps: int
    ) -> list[tuple[float, float, bool]]:
        """The sampler's levels ``(phase, step size c, with noise)``: ``noisy_steps`` levels
        ``phase_i = (T - i) / T + phase_eps`` with ``c_i = alpha sigma(phase_i)^2 /
        sigma(phase_eps)^2``, then ``clean_steps`` noise-free levels at ``phase_eps`` with
        ``c = clean_step``."""
        cfg = self.config
        T = noisy_steps
        ref = float(self.sigma(cfg.phase_eps)) ** 2
        plan = []
        for i in range(T):
            phase = (T - i) / T + cfg.phase_eps
            plan.append((phase, cfg.step_alpha * float(self.sigma(phase)) ** 2 / ref, True))
        return plan + [(cfg.phase_eps, cfg.clean_step, False)] * clean_steps

    # ------------------------------------------------------------------ public API
    def encode(
        self, points: Any, graphs: Sequence[Tensor] | None = None, return_graphs: bool = False
    ) -> Tensor | tuple[Tensor, list[Tensor]]:
        """Equivariant latent code ``Z (B, C, 3)`` of ``points (B, N, 3)`` in metres.

        ``graphs``: a one-element list with a kNN graph ``(B, N, k)`` to reuse (the form
        :meth:`equigrasp.core.model.EquiGraspFlow.encode` returns); ``return_graphs=True``
        also returns the graph used, as such a list.
        """
        p, _ = self._points(points)
        scaled, _ = self._normalise(p)
        z, idx = self.encoder(scaled, None if graphs is None else graphs[0])
        z = z.transpose(-1, -2)
        return (z, [idx]) if return_graphs else z

    def energy(self, points: Any, grasps: Any, t: Any) -> Tensor:
        """Energy ``(B, M)`` of grasps ``(B, M, 4, 4)`` (or ``(M, 4, 4)``) in metres for
        clouds ``(B, N, 3)`` (or ``(N, 3)``) at diffusion times ``t`` (a number or
        ``(B, M)``)."""
        p, _ = self._points(points)
        scaled, mu = self._normalise(p)
        R, x = self._scaled_poses(grasps, mu, "grasps")
        return self._energy(self._condition(scaled), R, x, self._time(t, R.shape[:2]))

    def score(self, points: Any, grasps: Any, t: Any) -> Tensor:
        """Score ``(B, M, 6)``: ``-grad_d E(T exp(d))`` at ``d = 0``, ``[rotation (gripper
        frame), translation (cloud frame, scaled units)]``; arguments as :meth:`energy`."""
        p, _ = self._points(points)
        scaled, mu = self._normalise(p)
        R, x = self._scaled_poses(grasps, mu, "grasps")
        return self._score(self._condition(scaled), R, x, self._time(t, R.shape[:2]))

    def sdf(self, points: Any, queries: Any, t: float = 0.0) -> Tensor:
        """SDF head ``(B, Q)`` at ``queries (B, Q, 3)`` metres (or ``(Q, 3)``), in metres,
        at diffusion time ``t``."""
        p, _ = self._points(points)
        scaled, mu = self._normalise(p)
        s = self.config.position_scale
        q = _as_tensor(queries, "queries", p.dtype, p.device)
        if q.dim() == 2:
            q = q.unsqueeze(0)
        if q.dim() != 3 or q.shape[0] != p.shape[0] or q.shape[-1] != 3:
            raise ValueError(f"queries must have shape ({p.shape[0]}, Q, 3), got {tuple(q.shape)}")
        qs = ((q - mu.unsqueeze(1)) * s).unsqueeze(1)  # (B, 1, Q, 3)
        tt = qs.new_full(qs.shape[:3], float(t))
        out = self._point_features(self._condition(scaled), qs, tt)
        return out[:, 0, :, 0] / s

    def loss(
        self,
        points: Any,
        grasps: Sequence[Tensor] | Tensor,
        mask: Tensor | None = None,
        generator: torch.Generator | None = None,
        return_parts: bool = False,
        precision: str = "full",
    ) -> Tensor | tuple[Tensor, dict[str, Tensor]]:
        """Denoising score matching on SE(3) plus the SDF loss (module docstring).

        Args:
            points: ``(B, N, 3)`` clouds in metres.
            grasps: a list of ``B`` tensors ``(G_b, 4, 4)`` or one ``(B, G, 4, 4)`` tensor
                with ``mask (B, G)`` marking the valid ones.
            generator: RNG for the times, the noise and the SDF query points.
            return_parts: also return ``{"rotation", "translation", "sdf"}`` (the weighted
                score errors of the two halves, mean over grasps, and the SDF loss).
            precision: ``full`` or ``bf16`` (:data:`PRECISIONS`; the same random draws).

        Returns:
            ``rotation + translation + sdf_weight * sdf``.
        """
        cfg = self.config
        p, _ = self._points(points)
        checked = fast.check_precision(
            precision, self._ref.dtype, device=self._ref.device, allowed=PRECISIONS
        )
        bf16 = checked == "bf16"
        B = p.shape[0]
        dtype, device = p.dtype, p.device
        if isinstance(grasps, Tensor | np.ndarray):
            g = _as_tensor(grasps, "grasps", dtype, device)
            if g.dim() != 4 or g.shape[0] != B or g.shape[-2:] != (4, 4):
                raise ValueError(f"grasps must have shape ({B}, G, 4, 4), got {tuple(g.shape)}")
            if mask is None:
                mask = torch.ones(g.shape[:2], dtype=torch.bool, device=device)
            elif tuple(mask.shape) != tuple(g.shape[:2]):
                raise ValueError(
                    f"mask must have shape {tuple(g.shape[:2])}, got {tuple(mask.shape)}"
                )
            mask = mask.to(device=device, dtype=torch.bool)
            flat = g[mask]
            rows = torch.arange(B, device=device).unsqueeze(1).expand_as(mask)[mask]
        else:
            if len(grasps) != B:
                raise ValueError(f"got {len(grasps)} grasp sets for {B} point clouds")
            gl = [_as_tensor(gb, f"grasps[{i}]", dtype, device) for i, gb in enumerate(grasps)]
            for i, gb in enumerate(gl):
                if gb.dim() != 3 or gb.shape[-2:] != (4, 4):
                    raise ValueError(
                        f"grasps[{i}] must have shape (G, 4, 4), got {tuple(gb.shape)}"
                    )
            flat = torch.cat(gl, 0)
            rows = torch.cat(
                [
                    torch.full((len(gb),), i, device=device, dtype=torch.long)
                    for i, gb in enumerate(gl)
                ]
            )
        if flat.shape[0] == 0:
            raise ValueError("no grasps given: every cloud needs at least one grasp")

        scaled, mu = self._normalise(p)
        s = cfg.position_scale
        R1, x1 = from_homogeneous(flat)
        x1 = (x1 - mu[rows]) * s
        M = flat.shape[0]

        t = cfg.t_min + (1.0 - cfg.t_min) * randn(
            M, dtype=dtype, device=device, generator=generator, uniform=True
        )
        sig = self.sigma(t).unsqueeze(-1)  # (M, 1)
        eps = randn(M, 6, dtype=dtype, device=device, generator=generator)
        noise = sig * eps
        Rn = R1 @ so3_exp(noise[:, :3])
        xn = x1 + noise[:, 3:]

        cond = self._condition(scaled, bf16=bf16)
        # one grasp per row: the flat grasps as M clouds of one grasp each
        score = self._score(
            cond.index(rows), Rn.unsqueeze(1), xn.unsqueeze(1), t.unsqueeze(1), create_graph=True
        )[:, 0]
        err = sig * score + eps  # sigma^2 |s + eps / sigma|^2
        rot = (err[:, :3] ** 2).sum(-1).mean()
        trans = (err[:, 3:] ** 2).sum(-1).mean()

        # SDF queries: half near cloud points, half uniform in the enlarged bounding box
        Q = cfg.sdf_points
        n_near = Q // 2
        N = scaled.shape[1]
        pick = (
            (randn(B, n_near, dtype=dtype, device=device, generator=generator, uniform=True) * N)
            .long()
            .clamp_(max=N - 1)
        )
        near = scaled.gather(1, pick.unsqueeze(-1).expand(-1, -1, 3))
        near = near + cfg.sdf_near_std * randn(
            B, n_near, 3, dtype=dtype, device=device, generator=generator
        )
        lo = scaled.amin(1, keepdim=True) - cfg.sdf_margin
        hi = scaled.amax(1, keepdim=True) + cfg.sdf_margin
        far = lo + (hi - lo) * randn(
            B, Q - n_near, 3, dtype=dtype, device=device, generator=generator, uniform=True
        )
        queries = torch.cat((near, far), 1)  # (B, Q, 3)
        tq = randn(B, 1, Q, dtype=dtype, device=device, generator=generator, uniform=True)
        with torch.no_grad():
            target = torch.cdist(queries, scaled).amin(-1)
        pred = self._point_features(cond, queries.unsqueeze(1), tq)[:, 0, :, 0]
        clip = cfg.sdf_clip
        sdf = (pred.clamp(max=clip) - target.clamp(max=clip)).abs().mean()

        total = rot + trans + cfg.sdf_weight * sdf
        if return_parts:
            return total, {
                "rotation": rot.detach(),
                "translation": trans.detach(),
                "sdf": sdf.detach(),
            }
        return total

    @torch.no_grad()
    def sample(
        self,
        points: Any,
        num_grasps: int,
        generator: torch.Generator | None = None,
        initial: Any = None,
        graphs: Sequence[Tensor] | None = None,
        noisy_steps: int | None = None,
        clean_steps: int | None = None,
        inner_steps: int | None = None,
        chunk: int = 256,
        precision: str = "full",
        steps: Any = None,
        guidance: Any = None,
        solver: Any = None,
    ) -> Tensor:
        """Annealed Langevin sampling for ``points (B, N, 3)`` (or ``(N, 3)``) in metres.

        Args:
            num_grasps: grasps per cloud ``n``.
            generator: RNG for the initial poses and the Langevin noise.
            initial: optional initial poses ``(B, n, 4, 4)`` (or ``(n, 4, 4)``) in metres.
            graphs: optional kNN graph to reuse (see :meth:`encode`).
            noisy_steps, clean_steps, inner_steps: override the config's sampler lengths.
            chunk: grasps per score evaluation (memory and speed only).
            precision: ``full`` or ``bf16`` (:data:`PRECISIONS`; the same random draws).
            steps, guidance, solver: options of the flow model's sampler, accepted so that
                one call samples any model; ignored here.

        Returns:
            ``(B, n, 4, 4)`` grasp poses (``(n, 4, 4)`` for an unbatched cloud), metres.
        """
        del steps, guidance, solver
        cfg = self.config
        p, batched = self._points(points)
        checked = fast.check_precision(
            precision, self._ref.dtype, device=self._ref.device, allowed=PRECISIONS
        )
        bf16 = checked == "bf16"
        B = p.shape[0]
        if isinstance(num_grasps, bool) or not isinstance(num_grasps, int | np.integer):
            raise ValueError(f"num_grasps must be an integer, got {num_grasps!r}")
        if num_grasps <= 0:
            raise ValueError(f"num_grasps must be positive, got {num_grasps}")
        lengths = {}
        for name, v in (
            ("noisy_steps", noisy_steps),
            ("clean_steps", clean_steps),
            ("inner_steps", inner_steps),
        ):
            v = getattr(cfg, name) if v is None else v
            lo = 1 if name == "inner_steps" else 0
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
                raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
            lengths[name] = int(v)
        if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
            raise ValueError(f"chunk must be a positive integer, got {chunk!r}")
        n = int(num_grasps)
        scaled, mu = self._normalise(p)
        s = cfg.position_scale
        if initial is None:
            R, x = sample_prior((B, n), p.dtype, p.device, generator)
        else:
            T0 = _as_tensor(initial, "initial", p.dtype, p.device)
            if T0.dim() == 3:
                T0 = T0.unsqueeze(0)
            if tuple(T0.shape) != (B, n, 4, 4):
                raise ValueError(f"initial must have shape ({B}, {n}, 4, 4), got {tuple(T0.shape)}")
            R, x = from_homogeneous(T0)
            x = (x - mu.unsqueeze(1)) * s
        cond = self._condition(scaled, None if graphs is None else graphs[0], bf16)

        def score(R: Tensor, x: Tensor, phase: float) -> Tensor:
            out = []
            for a in range(0, n, chunk):
                Rc, xc = R[:, a : a + chunk], x[:, a : a + chunk]
                tt = Rc.new_full(Rc.shape[:2], phase)
                out.append(self._score(cond, Rc, xc, tt))
            return torch.cat(out, 1)

        plan = self.langevin_schedule(lengths["noisy_steps"], lengths["clean_steps"])
        for phase, c, noisy in plan:
            for _ in range(lengths["inner_steps"]):
                d = (0.5 * c) * score(R, x, phase)
                if noisy and cfg.noise_std > 0:
                    xi = randn(B, n, 6, dtype=p.dtype, device=p.device, generator=generator)
                    # translation noise drawn in the gripper frame (the same isotropic law):
                    # with fixed draws, rotating the cloud and the initial poses rotates
                    # the samples exactly
                    xi = torch.cat((xi[..., :3], (R @ xi[..., 3:, None])[..., 0]), -1)
                    d = d + (math.sqrt(c) * cfg.noise_std) * xi
                R = R @ so3_exp(d[..., :3])
                x = x + d[..., 3:]
        out = to_homogeneous(R, x / s + mu.unsqueeze(1))
        return out if batched else out[0]

    # ------------------------------------------------------------------ persistence
    def save_pretrained(
        self, directory: str | Path, metadata: dict[str, Any] | None = None
    ) -> Path:
        """Write ``config.json`` and ``model.safetensors`` (no pickle) into ``directory``."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        cfg = {
            "format": FORMAT,
            "model_type": MODEL_TYPE,
            "config": self.config.to_dict(),
            "metadata": metadata or {},
        }
        text = json.dumps(cfg, indent=2)
        atomic_write(d / CONFIG_NAME, lambda f: f.write_text(text))
        state = {k: v.detach().contiguous().cpu() for k, v in self.state_dict().items()}
        atomic_write(
            d / WEIGHTS_NAME,
            lambda f: save_file(
                state, str(f), metadata={"format": FORMAT, "model_type": MODEL_TYPE}
            ),
        )
        return d

    @classmethod
    def from_pretrained(
        cls,
        directory: str | Path,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> SE3DiF:
        """Load a model written by :meth:`save_pretrained`."""
        d = Path(directory)
        cfg_path, w_path = d / CONFIG_NAME, d / WEIGHTS_NAME
        for f in (cfg_path, w_path):
            if not f.is_file():
                raise FileNotFoundError(f"model file not found: {f}")
        try:
            cfg = json.loads(cfg_path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"corrupt model config {cfg_path}: {exc}") from exc
        if (
            not isinstance(cfg, dict)
            or cfg.get("format") != FORMAT
            or cfg.get("model_type") != MODEL_TYPE
        ):
            raise ValueError(
                f"{cfg_path} is not an SE(3)-DiF config (format {FORMAT}, model_type {MODEL_TYPE})"
            )
        try:
            state = load_file(str(w_path))
        except (SafetensorError, OSError) as exc:
            raise ValueError(f"corrupt weights file {w_path}: {exc}") from exc
        conf = dict(cfg["config"]) if isinstance(cfg.get("config"), dict) else cfg.get("config")
        if isinstance(conf, dict) and "invariant" not in conf:
            # saved before the switch existed, when every model was the invariant variant
            # (whose frame layer the original inputs do not have)
            conf["invariant"] = "frame.weight" in state
        model = cls(SE3DiFConfig.from_dict(conf))
        try:
            model.load_state_dict(state, strict=True)
        except RuntimeError as exc:
            raise ValueError(f"weights in {w_path} do not match its config: {exc}") from exc
        return model.to(device=device, dtype=dtype)
