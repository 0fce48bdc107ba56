"""6-DOF GraspNet's grasp sampler (Mousavian et al., ICCV 2019): a conditional VAE on PointNet++.

The baseline of the EquiGraspFlow paper's comparison, sampler only (no evaluator, no
refinement). Units are metres; the cloud is centred at its mean inside the model and the
grasp's translation is predicted relative to that centre.

- Encoder: every point carries ``[xyz, g]`` with ``g`` the grasp's flattened 4x4 pose in the
  centred frame (16 numbers, as the original: its last row is the constant ``0 0 0 1``);
  a :class:`~equigrasp.baselines.pointnet2.PointNet2Backbone` and two linear heads give the
  mean and log-variance of a 2-D latent ``z``.
- Decoder: every point carries ``[xyz, z]``; a second backbone and linear heads give a unit
  quaternion (``w, x, y, z``, normalised), a translation and a confidence (sigmoid).
- Loss (per (cloud, grasp) pair, averaged): ``conf * L1 + w_c * (-log conf) + w_kl * KL``,
  with ``L1`` the mean over GraspNet's six control points
  (:func:`equigrasp.gripper.control_points`) of the L1 distance between the predicted
  and the ground-truth grasp's points. The original's sampler uses the plain (not the
  symmetric) control points for the reconstruction. Defaults ``w_c = 1``, ``w_kl = 0.01``.
- Sampling: ``z ~ N(0, I)``, decode.

Each (cloud, grasp) pair is one training sample: :meth:`GraspNetVAE.loss` uses at most
``config.grasps_per_cloud`` (64, the original's ``num_grasps_per_object``) grasps of each
cloud, drawn without replacement. BatchNorm statistics are over the pairs of one call.

Checkpoints. :meth:`GraspNetVAE.save_pretrained` writes the sampler (decoder) only by
default: the full cVAE has 3,861,644 parameters (15.4 MB in float32), the decoder that
:meth:`~GraspNetVAE.sample` needs 1,932,424 (7.7 MB). ``include_encoder=True`` writes both
(needed to train on from the folder); a model loaded without its encoder samples but
refuses :meth:`~GraspNetVAE.loss`.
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

from equigrasp import _io
from equigrasp.baselines.pointnet2 import PointNet2Backbone
from equigrasp.core import fast
from equigrasp.gripper import control_points

__all__ = ["FORMAT", "MODEL_TYPE", "GraspNetConfig", "GraspNetVAE", "quaternion_to_matrix"]

FORMAT = "equigrasp-baseline-v1"
MODEL_TYPE = "graspnet"
CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
#: State-dict prefixes of the parts only training needs (left out of sampler checkpoints).
ENCODER_PREFIXES = ("encoder.", "latent.")
#: :meth:`GraspNetVAE.sample` keywords of other models' samplers, accepted and unused.
IGNORED_SAMPLE_KEYWORDS = frozenset({"steps", "guidance", "solver", "graphs"})
#: ``precision`` values (:data:`equigrasp.core.fast.PRECISIONS` but ``fast32``, which is
#: EquiGraspFlow's own kernels): ``full`` (the parameters'
#: dtype throughout, the reference) or ``bf16`` (the PointNet++ backbones under bfloat16
#: autocast; the heads, the latent, the loss and all geometry in float32).
PRECISIONS = ("full", "bf16")


def _positive_ints(name: str, value: Any, length: int | None = None) -> tuple[int, ...]:
    try:
        out = tuple(int(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a list of positive integers, got {value!r}") from None
    if not out or min(out) < 1 or (length is not None and len(out) != length):
        size = f"{length} " if length is not None else ""
        raise ValueError(f"{name} must be a list of {size}positive integers, got {value!r}")
    return out


@dataclass
class GraspNetConfig:
    """Architecture and loss constants; the defaults are the original's (``model_scale`` 1).

    Attributes:
        latent_size: dimension of the latent ``z``.
        npoint: FPS centres of the two sampling SA levels.
        radius: their ball-query radii (metres).
        nsample: their neighbours per centre.
        sa_widths: shared-MLP widths of the three SA levels (the last groups all points).
        fc_widths: FC layers after the SA levels (Linear, BatchNorm, ReLU each).
        kl_weight: weight of the KL term.
        confidence_weight: weight of the ``-log(confidence)`` term.
        grasps_per_cloud: at most this many grasps of each cloud per :meth:`~GraspNetVAE.loss`.
        init_gain: std of the normal initialisation of the linear weights (and of the
            BatchNorm scales around 1), as the original's ``init_type normal``.
        sample_chunk: (cloud, latent) pairs per decoder pass in sampling (memory only).
    """

    latent_size: int = 2
    npoint: tuple[int, ...] = (128, 32)
    radius: tuple[float, ...] = (0.02, 0.04)
    nsample: tuple[int, ...] = (64, 128)
    sa_widths: tuple[tuple[int, ...], ...] = ((64, 64, 128), (128, 128, 256), (256, 256, 512))
    fc_widths: tuple[int, ...] = (1024, 1024)
    kl_weight: float = 0.01
    confidence_weight: float = 1.0
    grasps_per_cloud: int = 64
    init_gain: float = 0.02
    sample_chunk: int = 32

    def __post_init__(self) -> None:
        self.latent_size = _positive_ints("latent_size", [self.latent_size])[0]
        self.npoint = _positive_ints("npoint", self.npoint, 2)
        self.nsample = _positive_ints("nsample", self.nsample, 2)
        if isinstance(self.sa_widths, str) or len(self.sa_widths) != 3:
            raise ValueError(f"sa_widths must be 3 lists of widths, got {self.sa_widths!r}")
        self.sa_widths = tuple(
            _positive_ints(f"sa_widths[{i}]", w) for i, w in enumerate(self.sa_widths)
        )
        self.fc_widths = _positive_ints("fc_widths", self.fc_widths)
        try:
            self.radius = tuple(float(r) for r in self.radius)
        except (TypeError, ValueError):
            raise ValueError(f"radius must be 2 positive numbers, got {self.radius!r}") from None
        if len(self.radius) != 2 or not all(r > 0 and math.isfinite(r) for r in self.radius):
            raise ValueError(f"radius must be 2 positive numbers, got {self.radius!r}")
        if self.npoint[1] > self.npoint[0]:
            raise ValueError(
                f"npoint[1] must be <= npoint[0] (it samples the first level's centres), "
                f"got {list(self.npoint)}"
            )
        for name in ("kl_weight", "confidence_weight"):
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, int | float)
                or not math.isfinite(v)
                or v < 0
            ):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if not (isinstance(self.init_gain, int | float) and 0 < self.init_gain < math.inf):
            raise ValueError(f"init_gain must be a positive number, got {self.init_gain!r}")
        for name in ("grasps_per_cloud", "sample_chunk"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict (tuples as lists)."""
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = [list(x) if isinstance(x, tuple) else x for x in v]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GraspNetConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error."""
        if not isinstance(d, dict):
            raise ValueError(f"a GraspNet config must be a mapping, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(
                f"unknown GraspNet config keys: {sorted(unknown)}; known: {sorted(known)}"
            )
        return cls(**d)


def quaternion_to_matrix(q: Tensor) -> Tensor:
    """Rotation matrices ``(..., 3, 3)`` of unit quaternions ``q (..., 4)`` in ``w, x, y, z``
    order (GraspNet's convention)."""
    w, x, y, z = q.unbind(-1)
    rows = (
        torch.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)), -1),
        torch.stack((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)), -1),
        torch.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), -1),
    )
    return torch.stack(rows, -2)


def _backbone_precision(precision: str, ref: Tensor) -> contextlib.AbstractContextManager[Any]:
    """The context the backbones run in for ``precision`` (one-line error on a bad value,
    :func:`equigrasp.core.fast.check_precision`)."""
    checked = fast.check_precision(precision, ref.dtype, device=ref.device, allowed=PRECISIONS)
    if checked == "full":
        return contextlib.nullcontext()
    return torch.autocast(ref.device.type, dtype=torch.bfloat16)


def _as_float(x: Any, name: str, ref: Tensor) -> Tensor:
    if isinstance(x, np.ndarray):
        x = torch.from_numpy(x)
    if not isinstance(x, Tensor):
        raise ValueError(f"{name} must be a torch.Tensor or numpy array, got {type(x).__name__}")
    if x.is_complex() or x.dtype == torch.bool:
        raise ValueError(f"{name} must be a real array, got {x.dtype}")
    x = x.to(device=ref.device, dtype=ref.dtype)
    if not torch.isfinite(x).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return x


class GraspNetVAE(nn.Module):
    """6-DOF GraspNet's cVAE grasp sampler with EquiGraspFlow's model interface.

    Example::

        model = GraspNetVAE()                              # or GraspNetVAE.from_pretrained(d)
        loss = model.loss(points, [grasps_0, grasps_1])    # points (2, 1024, 3) in metres
        poses = model.sample(points, num_grasps=100)       # (2, 100, 4, 4) in metres
    """

    def __init__(self, config: GraspNetConfig | None = None, **overrides: Any) -> None:
        super().__init__()
        if config is None:
            config = GraspNetConfig(**overrides)
        elif overrides:
            config = GraspNetConfig(**{**config.to_dict(), **overrides})
        self.config = config
        c = config
        geo = dict(
            npoint=c.npoint,
            radius=c.radius,
            nsample=c.nsample,
            sa_widths=c.sa_widths,
            fc_widths=c.fc_widths,
        )
        self.encoder = PointNet2Backbone(16, **geo)
        width = self.encoder.out_channels
        self.latent = nn.ModuleDict(
            {"mu": nn.Linear(width, c.latent_size), "logvar": nn.Linear(width, c.latent_size)}
        )
        self.decoder = PointNet2Backbone(c.latent_size, **geo)
        self.head_q = nn.Linear(width, 4)
        self.head_t = nn.Linear(width, 3)
        self.head_confidence = nn.Linear(width, 1)
        self.register_buffer(
            "control_points",
            torch.as_tensor(control_points(), dtype=torch.float32),
            persistent=False,
        )
        #: ``False`` for a model loaded from a sampler-only folder (no training possible).
        self.has_encoder = True
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """The original's ``normal`` initialisation: linear weights ``N(0, gain)``,
        BatchNorm scales ``N(1, gain)`` and shifts 0; linear biases keep PyTorch's default."""
        g = float(self.config.init_gain)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.normal_(m.weight, 0.0, g)
            elif isinstance(m, nn.BatchNorm1d):
                nn.init.normal_(m.weight, 1.0, g)
                nn.init.zeros_(m.bias)

    # ------------------------------------------------------------------ helpers
    @property
    def _ref(self) -> Tensor:
        return self.head_q.weight

    def _points(self, points: Any) -> tuple[Tensor, bool]:
        """Validate a cloud ``(N, 3)`` or ``(B, N, 3)``; returns ``(B, N, 3)`` and batched."""
        p = _as_float(points, "points", self._ref)
        batched = p.dim() == 3
        if p.dim() == 2:
            p = p.unsqueeze(0)
        if p.dim() != 3 or p.shape[-1] != 3:
            raise ValueError(f"points must have shape (N, 3) or (B, N, 3), got {tuple(p.shape)}")
        if p.shape[0] == 0:
            raise ValueError("points has an empty batch")
        if p.shape[1] < self.config.npoint[0]:
            raise ValueError(
                f"points has {p.shape[1]} points per cloud; GraspNet's first set abstraction "
                f"samples {self.config.npoint[0]} centres and needs at least as many"
            )
        return p, batched

    def _grasp_sets(self, grasps: Any, B: int) -> list[Tensor]:
        """A list of ``B`` tensors ``(G_b, 4, 4)`` from a list or a ``(B, G, 4, 4)`` array."""
        if isinstance(grasps, Tensor | np.ndarray):
            g = _as_float(grasps, "grasps", self._ref)
            if g.dim() != 4 or g.shape[0] != B or g.shape[-2:] != (4, 4):
                raise ValueError(f"grasps must have shape ({B}, G, 4, 4), got {tuple(g.shape)}")
            return list(g.unbind(0))
        if len(grasps) != B:
            raise ValueError(f"got {len(grasps)} grasp sets for {B} point clouds")
        out = []
        for i, gb in enumerate(grasps):
            gb = _as_float(gb, f"grasps[{i}]", self._ref)
            if gb.dim() != 3 or gb.shape[-2:] != (4, 4):
                raise ValueError(f"grasps[{i}] must have shape (G, 4, 4), got {tuple(gb.shape)}")
            if len(gb) == 0:
                raise ValueError(f"grasps[{i}] is empty: every cloud needs at least one grasp")
            out.append(gb)
        return out

    def grasp_control_points(self, R: Tensor, t: Tensor) -> Tensor:
        """GraspNet's six control points ``(..., 6, 3)`` of poses ``R (..., 3, 3)``,
        ``t (..., 3)``."""
        cp = self.control_points.to(R.dtype)
        return cp @ R.transpose(-1, -2) + t.unsqueeze(-2)

    def _require_encoder(self) -> None:
        if not self.has_encoder:
            raise ValueError(
                "this GraspNet model was loaded from a sampler-only folder (no encoder): it "
                "can sample but not compute the training loss; save with include_encoder=True"
            )

    def _code(
        self,
        backbone: PointNet2Backbone,
        centred: Tensor,
        extra: Tensor,
        rows: Tensor,
        geometry: Any,
        precision: str,
    ) -> Tensor:
        """``backbone``'s codes ``(P, C)`` at ``precision``, in ``centred``'s dtype."""
        with _backbone_precision(precision, self._ref):
            code = backbone(centred, extra, rows, geometry)
        return code.to(centred.dtype)

    def posterior(
        self,
        centred: Tensor,
        rows: Tensor,
        grasps: Tensor,
        geometry: Any = None,
        precision: str = "full",
    ) -> tuple[Tensor, Tensor]:
        """Latent mean and log-variance ``(P, L)`` of the pairs ``(centred[rows], grasps)``.

        ``centred (B, N, 3)``: clouds minus their means; ``grasps (P, 4, 4)`` in the same
        centred frame; ``geometry``: :meth:`PointNet2Backbone.geometry` of ``centred``;
        ``precision``: of the backbone (:data:`PRECISIONS`).
        """
        self._require_encoder()
        extra = grasps.reshape(len(grasps), 16)
        code = self._code(self.encoder, centred, extra, rows, geometry, precision)
        return self.latent["mu"](code), self.latent["logvar"](code)

    def decode(
        self,
        centred: Tensor,
        rows: Tensor,
        z: Tensor,
        geometry: Any = None,
        precision: str = "full",
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Unit quaternions ``(P, 4)`` (w, x, y, z), translations ``(P, 3)`` in the centred
        frame and confidences ``(P,)`` for the pairs ``(centred[rows], z (P, L))``
        (``precision``: of the backbone, :data:`PRECISIONS`)."""
        code = self._code(self.decoder, centred, z, rows, geometry, precision)
        q = torch.nn.functional.normalize(self.head_q(code), p=2, dim=-1)
        conf = torch.sigmoid(self.head_confidence(code))[:, 0]
        return q, self.head_t(code), conf

    # ------------------------------------------------------------------ public API
    def loss(
        self,
        points: Any,
        grasps: Sequence[Tensor] | Tensor,
        generator: torch.Generator | None = None,
        return_parts: bool = False,
        precision: str = "full",
    ) -> Tensor | tuple[Tensor, dict[str, Tensor]]:
        """The cVAE loss, mean over (cloud, grasp) pairs (module docstring).

        Args:
            points: ``(B, N, 3)`` clouds in metres.
            grasps: a list of ``B`` tensors ``(G_b, 4, 4)`` (successful grasps, the clouds'
                frame), or one ``(B, G, 4, 4)`` tensor; at most ``config.grasps_per_cloud``
                of each cloud are used (a random subset when there are more).
            generator: RNG for the grasp subsets and the reparameterisation noise (on the
                model's device).
            return_parts: also return ``reconstruction`` (confidence-weighted L1),
                ``confidence`` (the weighted ``-log`` term), ``kl`` (weighted) and
                ``control_point_l1`` (the unweighted mean L1, metres).
            precision: ``full`` or ``bf16`` (:data:`PRECISIONS`: the backbones in bfloat16,
                the same random draws).
        """
        p, _ = self._points(points)
        _backbone_precision(precision, self._ref)  # a bad value fails before any work
        B = p.shape[0]
        sets = self._grasp_sets(grasps, B)
        self._require_encoder()
        device, dtype = p.device, p.dtype
        k = self.config.grasps_per_cloud
        chosen, rows = [], []
        for i, gb in enumerate(sets):
            if len(gb) > k:
                gb = gb[torch.randperm(len(gb), generator=generator, device=device)[:k]]
            chosen.append(gb)
            rows.append(torch.full((len(gb),), i, dtype=torch.long, device=device))
        T = torch.cat(chosen, 0)
        r = torch.cat(rows, 0)
        P = len(T)
        if self.training and P < 2:
            raise ValueError(
                "GraspNet's BatchNorm needs at least 2 (cloud, grasp) pairs per training call, "
                "got 1"
            )
        mu = p.mean(1)
        centred = p - mu.unsqueeze(1)
        Tc = T.clone()
        Tc[:, :3, 3] = T[:, :3, 3] - mu[r]
        geometry = self.decoder.geometry(centred)  # both backbones sample alike
        z_mu, z_logvar = self.posterior(centred, r, Tc, geometry, precision)
        L = self.config.latent_size
        eps = torch.randn(P, L, generator=generator, device=device, dtype=dtype)
        z = z_mu + eps * torch.exp(0.5 * z_logvar)
        q, t, conf = self.decode(centred, r, z, geometry, precision)
        pred = self.grasp_control_points(quaternion_to_matrix(q), t)
        target = self.grasp_control_points(Tc[:, :3, :3], Tc[:, :3, 3])
        err = (pred - target).abs().sum(-1).mean(-1)  # (P,)
        recon = (err * conf).mean()
        conf_term = -self.config.confidence_weight * torch.log(conf.clamp_min(1e-10)).mean()
        kl = -0.5 * (1.0 + z_logvar - z_mu**2 - torch.exp(z_logvar)).sum(-1).mean()
        kl = self.config.kl_weight * kl
        total = recon + conf_term + kl
        if return_parts:
            return total, {
                "reconstruction": recon.detach(),
                "confidence": conf_term.detach(),
                "kl": kl.detach(),
                "control_point_l1": err.mean().detach(),
            }
        return total

    @torch.no_grad()
    def sample(
        self,
        points: Any,
        num_grasps: int,
        generator: torch.Generator | None = None,
        latent: Any = None,
        return_confidence: bool = False,
        precision: str = "full",
        **unused: Any,
    ) -> Tensor | tuple[Tensor, Tensor]:
        """Generate grasps for ``points (B, N, 3)`` (or ``(N, 3)``) in metres.

        The model runs in eval mode (BatchNorm running statistics) whatever its mode; the
        mode is restored afterwards.

        Args:
            num_grasps: grasps per cloud ``n``.
            generator: RNG of the latents ``z ~ N(0, I)`` (on the model's device).
            latent: optional latents ``(B, n, L)`` (or ``(n, L)``) instead of random ones,
                e.g. the same latents for rotated copies of a cloud.
            return_confidence: also return the decoder's confidences ``(B, n)``.
            precision: ``full`` or ``bf16`` (the decoder's backbone in bfloat16).
            **unused: ``steps``, ``guidance``, ``solver``, ``graphs`` (other models'
                sampler options) are accepted and ignored.

        Returns:
            ``(B, n, 4, 4)`` grasp poses (``(n, 4, 4)`` for an unbatched cloud), metres.
        """
        bad = set(unused) - IGNORED_SAMPLE_KEYWORDS
        if bad:
            raise ValueError(
                f"GraspNetVAE.sample got unknown options {sorted(bad)} (a cVAE has no ODE "
                "prior poses: pass latent= to fix its samples)"
            )
        p, batched = self._points(points)
        _backbone_precision(precision, self._ref)
        B = p.shape[0]
        if isinstance(num_grasps, bool) or not isinstance(num_grasps, int | np.integer):
            raise ValueError(f"num_grasps must be an integer, got {num_grasps!r}")
        if num_grasps <= 0:
            raise ValueError(f"num_grasps must be positive, got {num_grasps}")
        n, L = int(num_grasps), self.config.latent_size
        if latent is None:
            z = torch.randn(B, n, L, generator=generator, device=p.device, dtype=p.dtype)
        else:
            z = _as_float(latent, "latent", self._ref)
            if z.dim() == 2:
                z = z.unsqueeze(0)
            if tuple(z.shape) != (B, n, L):
                raise ValueError(f"latent must have shape ({B}, {n}, {L}), got {tuple(z.shape)}")
        was_training = self.training
        self.eval()
        try:
            mu = p.mean(1)
            centred = p - mu.unsqueeze(1)
            geometry = self.decoder.geometry(centred)
            rows = torch.arange(B, device=p.device).repeat_interleave(n)
            zf = z.reshape(B * n, L)
            qs, ts, cs = [], [], []
            step = self.config.sample_chunk
            for s in range(0, B * n, step):
                q, t, c = self.decode(
                    centred, rows[s : s + step], zf[s : s + step], geometry, precision
                )
                qs.append(q)
                ts.append(t)
                cs.append(c)
        finally:
            self.train(was_training)
        R = quaternion_to_matrix(torch.cat(qs)).reshape(B, n, 3, 3)
        t = torch.cat(ts).reshape(B, n, 3) + mu.unsqueeze(1)
        out = p.new_zeros(B, n, 4, 4)
        out[..., :3, :3] = R
        out[..., :3, 3] = t
        out[..., 3, 3] = 1.0
        conf = torch.cat(cs).reshape(B, n)
        if not batched:
            out, conf = out[0], conf[0]
        return (out, conf) if return_confidence else out

    # ------------------------------------------------------------------ persistence
    def save_pretrained(
        self,
        directory: str | Path,
        metadata: dict[str, Any] | None = None,
        include_encoder: bool = False,
    ) -> Path:
        """Write ``config.json`` and ``model.safetensors`` (no pickle) into ``directory``.

        ``include_encoder=False`` (default) writes the sampler only (decoder and heads,
        7.7 MB at the default size); ``True`` writes the whole cVAE (15.4 MB).
        """
        if include_encoder and not self.has_encoder:
            raise ValueError("include_encoder=True: this model has no encoder weights")
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        state = {
            k: v.detach().contiguous().cpu()
            for k, v in self.state_dict().items()
            if include_encoder or not k.startswith(ENCODER_PREFIXES)
        }
        cfg = {
            "format": FORMAT,
            "model_type": MODEL_TYPE,
            "config": self.config.to_dict(),
            "includes_encoder": bool(include_encoder),
            "metadata": metadata or {},
        }
        text = json.dumps(cfg, indent=2)
        meta = {"format": FORMAT, "model_type": MODEL_TYPE}
        _io.atomic_write(d / WEIGHTS_NAME, lambda tmp: save_file(state, str(tmp), metadata=meta))
        _io.atomic_write(d / CONFIG_NAME, lambda tmp: tmp.write_text(text))
        return d

    @classmethod
    def from_pretrained(
        cls,
        directory: str | Path,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> GraspNetVAE:
        """Load a model written by :meth:`save_pretrained` (in eval mode)."""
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
                f"{cfg_path} is not a GraspNet config (format {FORMAT}, model_type {MODEL_TYPE})"
            )
        model = cls(GraspNetConfig.from_dict(cfg.get("config", {})))
        try:
            state = load_file(str(w_path))
        except (SafetensorError, OSError) as exc:
            raise ValueError(f"corrupt weights file {w_path}: {exc}") from exc
        with_encoder = bool(cfg.get("includes_encoder", False))
        expected = {
            k for k in model.state_dict() if with_encoder or not k.startswith(ENCODER_PREFIXES)
        }
        if set(state) != expected:
            missing, extra = sorted(expected - set(state)), sorted(set(state) - expected)
            raise ValueError(
                f"weights in {w_path} do not match its config: missing {missing[:5]}, "
                f"unexpected {extra[:5]}"
            )
        try:
            model.load_state_dict(state, strict=with_encoder)
        except RuntimeError as exc:
            raise ValueError(f"weights in {w_path} do not match its config: {exc}") from exc
        model.has_encoder = with_encoder
        return model.to(device=device, dtype=dtype).eval()
