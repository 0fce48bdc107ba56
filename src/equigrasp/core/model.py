"""The EquiGraspFlow model: a VN-DGCNN encoder and a VN-MLP velocity field on SE(3).

Units and frames. Every public method takes point clouds and grasps in the caller's frame
and units (metres) and returns grasps the same way. Inside, clouds and positions are centred
on the cloud mean ``mu`` (translation equivariance) and multiplied by
``config.position_scale`` (the paper's "scale 8"); the prior's Gaussian has identity
covariance in those scaled units. Grasps are homogeneous matrices ``(..., 4, 4)`` in the
ACRONYM gripper frame (+z approach, x closing direction, origin at the hand base).

Exactness. For any rigid motion ``T'``, ``sample(T' P, initial=T' T0) == T' sample(P, T0)``
up to rounding (tested in float64 to 1e-9). In float32 the dynamic kNN graph can flip on
near-ties between rotated copies of a cloud; pass ``graphs=`` to reuse one graph.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

from equigrasp.core import fast
from equigrasp.core.flow import (
    SOLVERS,
    flow_matching_targets,
    geodesic_path,
    integrate,
    sample_prior,
)
from equigrasp.core.lie import from_homogeneous, randn, to_homogeneous
from equigrasp.core.vn import VelocityField, VNDGCNNEncoder

__all__ = ["EquiGraspFlow", "EquiGraspFlowConfig"]

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
FORMAT = "equigrasp-equigraspflow-v1"


@dataclass
class EquiGraspFlowConfig:
    """Architecture and training constants; the defaults are the paper's.

    Attributes:
        encoder_widths: EdgeConv output widths (five blocks).
        z_channels: channels of the pooled cloud code ``z``.
        k: neighbours of the dynamic kNN graph.
        field_hidden: hidden widths of the VN-MLP velocity field.
        slope: VN-LeakyReLU negative slope.
        eps: VN-LeakyReLU denominator epsilon.
        position_scale: positions are multiplied by this inside the model.
        p_uncond: probability of the null condition during training (guidance).
        chunk_elements: per-edge tensor elements per chunk of points (speed/memory only;
            the default, ~4 MB in float32, keeps a chunk in a core's L2 cache).
        moment_channels: not in the paper (default off): also feed the velocity field the
            four vectors ``M R_1, M R_2, M R_3, M x`` with ``M`` the centred, scaled cloud's
            second-moment matrix (see :class:`~equigrasp.core.vn.VelocityField`).
    """

    encoder_widths: tuple[int, ...] = (21, 21, 42, 85, 170)
    z_channels: int = 341
    k: int = 40
    field_hidden: tuple[int, ...] = (256, 256, 128, 128, 128)
    slope: float = 0.2
    eps: float = 1e-6
    position_scale: float = 8.0
    p_uncond: float = 0.2
    chunk_elements: int = 1 << 20
    moment_channels: bool = False

    def __post_init__(self) -> None:
        self.encoder_widths = tuple(int(w) for w in self.encoder_widths)
        self.field_hidden = tuple(int(w) for w in self.field_hidden)
        if not self.encoder_widths or min(self.encoder_widths) < 1:
            raise ValueError(f"encoder_widths must be positive, got {self.encoder_widths}")
        if not self.field_hidden or min(self.field_hidden) < 1:
            raise ValueError(f"field_hidden must be positive, got {self.field_hidden}")
        for name in ("z_channels", "k", "chunk_elements"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not (0.0 <= self.p_uncond < 1.0):
            raise ValueError(f"p_uncond must be in [0, 1), got {self.p_uncond}")
        if not (self.position_scale > 0 and math.isfinite(self.position_scale)):
            raise ValueError(f"position_scale must be positive, got {self.position_scale}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable dict."""
        d = asdict(self)
        d["encoder_widths"] = list(self.encoder_widths)
        d["field_hidden"] = list(self.field_hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EquiGraspFlowConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error."""
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown EquiGraspFlow config keys: {sorted(unknown)}")
        return cls(**d)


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


class EquiGraspFlow(nn.Module):
    """SE(3)-equivariant grasp-pose flow conditioned on a point cloud.

    Example::

        model = EquiGraspFlow()                          # or EquiGraspFlow.from_pretrained(d)
        loss = model.loss(points, [grasps_0, grasps_1])  # points (2, 1024, 3) in metres
        poses = model.sample(points, num_grasps=100)     # (2, 100, 4, 4) in metres
    """

    def __init__(self, config: EquiGraspFlowConfig | None = None, **overrides: Any) -> None:
        super().__init__()
        if config is None:
            config = EquiGraspFlowConfig(**overrides)
        elif overrides:
            config = EquiGraspFlowConfig(**{**config.to_dict(), **overrides})
        self.config = config
        self.encoder = VNDGCNNEncoder(
            config.encoder_widths,
            config.z_channels,
            config.k,
            config.slope,
            config.eps,
            config.chunk_elements,
        )
        self.field = VelocityField(
            config.z_channels,
            config.field_hidden,
            config.slope,
            config.eps,
            moments=config.moment_channels,
        )
        #: Precision of :meth:`sample` and :meth:`loss` when they are not given one:
        #: ``"full"`` (the parameters' dtype, the reference), ``"bf16"`` (bfloat16 matmuls,
        #: float32 elsewhere) or ``"fast32"`` (the same fast path in float32;
        #: :mod:`equigrasp.core.fast`). Not saved with the model.
        self.precision = "full"

    # ------------------------------------------------------------------ helpers
    @property
    def _ref(self) -> Tensor:
        return self.field.out.weight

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
        if p.shape[1] < self.config.k + 1:
            raise ValueError(
                f"points has {p.shape[1]} points per cloud; the kNN graph (k = "
                f"{self.config.k}) needs at least {self.config.k + 1}"
            )
        return p, batched

    def _normalise(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """``points (B, N, 3)`` metres -> centred, scaled cloud and its mean ``(B, 3)``."""
        mu = points.mean(1)
        return (points - mu.unsqueeze(1)) * self.config.position_scale, mu

    @staticmethod
    def moments(scaled: Tensor) -> Tensor:
        """Second-moment matrices ``(B, 3, 3)`` of centred clouds ``scaled (B, N, 3)``."""
        return scaled.transpose(-1, -2) @ scaled / scaled.shape[-2]

    def _precision(self, precision: str | None) -> str:
        """``precision`` (default :attr:`precision`), checked against the parameters' dtype."""
        return fast.check_precision(
            self.precision if precision is None else precision,
            self._ref.dtype,
            device=self._ref.device,
        )

    def _encode_scaled(
        self, scaled: Tensor, graphs: Sequence[Tensor] | None = None
    ) -> tuple[Tensor, list[Tensor]]:
        return self.encoder(scaled, graphs)

    # ------------------------------------------------------------------ public API
    def encode(
        self,
        points: Any,
        graphs: Sequence[Tensor] | None = None,
        return_graphs: bool = False,
        precision: str | None = None,
    ) -> Tensor | tuple[Tensor, list[Tensor]]:
        """Equivariant cloud code ``z (B, C_z, 3)`` of ``points (B, N, 3)`` in metres.

        ``z(R P + x) = z(P) R^T``. ``graphs`` (one ``(B, N, k)`` index tensor per EdgeConv
        block) reuses a kNN graph; ``return_graphs=True`` also returns the graphs used;
        ``precision``: ``"full"``, ``"bf16"`` or ``"fast32"`` (the encoder of
        :meth:`sample`'s fast path); default :attr:`precision`.
        """
        low = fast.matmul_dtype(self._precision(precision))
        p, _ = self._points(points)
        scaled, _ = self._normalise(p)
        if low is not None:
            z, used = fast.encode(self.encoder, scaled, graphs, low=low)
        else:
            z, used = self._encode_scaled(scaled, graphs)
        z = z.transpose(-1, -2)
        return (z, used) if return_graphs else z

    def loss(
        self,
        points: Any,
        grasps: Sequence[Tensor] | Tensor,
        mask: Tensor | None = None,
        generator: torch.Generator | None = None,
        return_parts: bool = False,
        precision: str | None = None,
    ) -> Tensor | tuple[Tensor, dict[str, Tensor]]:
        """Flow-matching loss ``E ||w - w*||^2 + ||v - v*||^2`` (scaled units), mean over grasps.

        Args:
            points: ``(B, N, 3)`` clouds in metres.
            grasps: a list of ``B`` tensors ``(G_b, 4, 4)`` (variable counts) or one
                ``(B, G, 4, 4)`` tensor, with ``mask (B, G)`` marking the valid ones.
            generator: RNG for the null-condition drop, the times and the prior samples.
            return_parts: also return the rotation and translation terms.
            precision: ``"full"``, ``"bf16"`` or ``"fast32"`` (encoder and field on the
                fast path with bfloat16 or float32 matmuls, the same random draws); default
                :attr:`precision`.
        """
        low = fast.matmul_dtype(self._precision(precision))
        p, _ = self._points(points)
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
        s = self.config.position_scale
        R1, x1 = from_homogeneous(flat)
        x1 = (x1 - mu[rows]) * s

        # Null condition (classifier-free guidance): dropped clouds get z = 0 and skip the encoder.
        keep = (
            randn(B, dtype=dtype, device=device, generator=generator, uniform=True)
            >= self.config.p_uncond
        )
        z = p.new_zeros(B, 3, self.config.z_channels)
        if bool(keep.any()):
            if low is not None:
                z_keep, _ = fast.encode(self.encoder, scaled[keep], low=low)
            else:
                z_keep, _ = self._encode_scaled(scaled[keep])
            z = z.index_put((keep.nonzero().squeeze(1),), z_keep)
        moment = None
        if self.config.moment_channels:  # null-condition rows get M = 0
            moment = self.moments(scaled) * keep.to(dtype).view(B, 1, 1)
        cond = self.field.condition(z, moment=moment).index(rows)

        M = flat.shape[0]
        R0, x0 = sample_prior((M,), dtype, device, generator)
        t = randn(M, dtype=dtype, device=device, generator=generator, uniform=True)
        Rt, xt = geodesic_path(R0, x0, R1, x1, t)
        w_star, v_star = flow_matching_targets(R0, x0, R1, x1)
        pose = torch.cat((Rt, xt.unsqueeze(-1)), -1)
        if low is not None:
            w, v = fast.field_forward(self.field, t, pose, cond, low=low)
        else:
            w, v = self.field(t, pose, cond)
        rot = ((w - w_star) ** 2).sum(-1).mean()
        trans = ((v - v_star) ** 2).sum(-1).mean()
        total = rot + trans
        if return_parts:
            return total, {"rotation": rot.detach(), "translation": trans.detach()}
        return total

    @torch.no_grad()
    def sample(
        self,
        points: Any,
        num_grasps: int,
        steps: int = 20,
        guidance: float = 2.0,
        solver: str = "rkmk4",
        initial: Any = None,
        generator: torch.Generator | None = None,
        graphs: Sequence[Tensor] | None = None,
        precision: str | None = None,
        code: Tensor | None = None,
    ) -> Tensor:
        """Generate grasps for ``points (B, N, 3)`` (or ``(N, 3)``) in metres.

        Args:
            num_grasps: grasps per cloud ``n``.
            steps: uniform ODE steps on ``[0, 1]``.
            guidance: classifier-free guidance weight ``beta``
                (``(1 - beta) u(null) + beta u(P)``; 1 is plain conditional sampling).
            solver: ``"rkmk4"`` or ``"euler"``.
            initial: optional prior samples ``(B, n, 4, 4)`` (or ``(n, 4, 4)``) in the
                caller's frame, e.g. fixed samples rotated with the object.
            generator: RNG for the prior samples.
            graphs: optional kNN graphs to reuse (see :meth:`encode`).
            precision: ``"full"`` (the parameters' dtype: the reference), ``"bf16"``
                (float32 models: bfloat16 matmuls in the field and the encoder's last layer,
                float32 kNN, nonlinearities and Lie-group updates) or ``"fast32"`` (the same
                path with float32 matmuls; see :mod:`equigrasp.core.fast`); default
                :attr:`precision`.
            code: the tensor ``encode(points, precision=...)`` returns for these same
                points at this precision, ``(B, C_z, 3)`` (or ``(C_z, 3)``): skips the
                encoder (``graphs`` then has no use and is refused), for several draws from
                one cloud. Computed under ``torch.no_grad()``, as ``sample`` runs, it gives
                bit for bit the grasps of a call without it (with autograd on, the
                encoder's kernels round differently).

        Returns:
            ``(B, n, 4, 4)`` grasp poses (``(n, 4, 4)`` for an unbatched cloud), metres.
        """
        low = fast.matmul_dtype(self._precision(precision))
        p, batched = self._points(points)
        B = p.shape[0]
        if isinstance(num_grasps, bool) or not isinstance(num_grasps, int | np.integer):
            raise ValueError(f"num_grasps must be an integer, got {num_grasps!r}")
        if num_grasps <= 0:
            raise ValueError(f"num_grasps must be positive, got {num_grasps}")
        if not isinstance(guidance, int | float) or not math.isfinite(guidance):
            raise ValueError(f"guidance must be a finite number, got {guidance!r}")
        if solver not in SOLVERS:
            raise ValueError(f"unknown solver {solver!r}; expected one of {SOLVERS}")
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise ValueError(f"steps must be a positive integer, got {steps!r}")
        n = int(num_grasps)
        scaled, mu = self._normalise(p)
        s = self.config.position_scale
        if initial is None:
            R0, x0 = sample_prior((B, n), p.dtype, p.device, generator)
        else:
            T0 = _as_tensor(initial, "initial", p.dtype, p.device)
            if T0.dim() == 3:
                T0 = T0.unsqueeze(0)
            if tuple(T0.shape) != (B, n, 4, 4):
                raise ValueError(f"initial must have shape ({B}, {n}, 4, 4), got {tuple(T0.shape)}")
            R0, x0 = from_homogeneous(T0)
            x0 = (x0 - mu.unsqueeze(1)) * s
        moment = self.moments(scaled) if self.config.moment_channels else None
        z = None
        if code is not None:
            if graphs is not None:
                raise ValueError("code and graphs: a given code needs no kNN graph; pass one")
            z = _as_tensor(code, "code", p.dtype, p.device)
            z = z.unsqueeze(0) if z.dim() == 2 else z
            want = (B, self.config.z_channels, 3)
            if tuple(z.shape) != want:
                raise ValueError(f"code must have shape {want} (encode()), got {tuple(z.shape)}")
            z = z.transpose(-1, -2)
        if low is not None:
            if z is None:
                z, _ = fast.encode(self.encoder, scaled, graphs, low=low)
            cond = self.field.condition(z, moment=moment)
            field = fast.guided_field(self.field, cond, float(guidance), low=low)
            R, x = fast.integrate(field, R0, x0, steps, solver)
        else:
            if z is None:
                z, _ = self._encode_scaled(scaled, graphs)
            field = self._guided_field(z, float(guidance), moment=moment)
            R, x = integrate(field, R0, x0, steps, solver)
        out = to_homogeneous(R, x / s + mu.unsqueeze(1))
        return out if batched else out[0]

    def _guided_field(self, z: Tensor, beta: float, chunk: int = 512, moment: Tensor | None = None):
        """Guided field for ``z (B, 3, C_z)`` over ``(B, n)`` poses, both branches batched.

        ``moment (B, 3, 3)``: the clouds' second moments (used with moment channels only).
        Grasps are evaluated ``chunk`` at a time (per cloud): for large ``n`` this keeps the
        elementwise work of the VN nonlinearities in cache (1000 grasps: ~30% faster).
        """
        fld = self.field
        cond = fld.condition(z, moment=moment)
        first, lift = cond.first.unsqueeze(1), cond.lift.unsqueeze(1)  # (B, 1, 3, .)
        mom = None if cond.moment is None else cond.moment.unsqueeze(1)  # (B, 1, 3, 3)
        mats = fld.matrices()

        def u1(tt: Tensor, R: Tensor, x: Tensor) -> tuple[Tensor, Tensor]:
            pose = torch.cat((R, x.unsqueeze(-1)), -1)
            hp, lp = fld.pose_part(pose, mats)
            if beta == 0.0:
                return fld.finish(hp, lp, tt, mats)
            hc, lc = hp + first, lp + lift  # the conditional branch
            if mom is not None:
                mh, ml = fld.moment_part(pose, mom)
                hc, lc = hc + mh, lc + ml
            if beta == 1.0:
                return fld.finish(hc, lc, tt, mats)
            h0 = torch.stack((hc, hp))
            l0 = torch.stack((lc, lp))
            w, v = fld.finish(h0, l0, tt, mats)
            return torch.lerp(w[1], w[0], beta), torch.lerp(v[1], v[0], beta)

        def u(t: float, R: Tensor, x: Tensor) -> tuple[Tensor, Tensor]:
            tt = R.new_tensor(t)
            n = R.shape[1]
            if n <= chunk:
                return u1(tt, R, x)
            parts = [u1(tt, R[:, s : s + chunk], x[:, s : s + chunk]) for s in range(0, n, chunk)]
            return torch.cat([p[0] for p in parts], 1), torch.cat([p[1] for p in parts], 1)

        return u

    # ------------------------------------------------------------------ persistence
    def save_pretrained(
        self, directory: str | Path, metadata: dict[str, Any] | None = None
    ) -> Path:
        """Write ``config.json`` and ``model.safetensors`` (no pickle) into ``directory``.

        Each file is written whole under a temporary name, given the mode the user's umask
        allows (safetensors alone makes 0600 files) and renamed, weights first.
        """
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        mask = os.umask(0)
        os.umask(mask)
        mode = 0o666 & ~mask
        cfg = {"format": FORMAT, "config": self.config.to_dict(), "metadata": metadata or {}}
        tmp = d / (CONFIG_NAME + ".tmp")
        tmp.write_text(json.dumps(cfg, indent=2))
        state = {k: v.detach().contiguous().cpu() for k, v in self.state_dict().items()}
        tmpw = d / (WEIGHTS_NAME + ".tmp")
        save_file(state, str(tmpw), metadata={"format": FORMAT})
        for t in (tmp, tmpw):
            os.chmod(t, mode)
        tmpw.replace(d / WEIGHTS_NAME)
        tmp.replace(d / CONFIG_NAME)
        return d

    @classmethod
    def from_pretrained(
        cls,
        directory: str | Path,
        device: torch.device | str | None = None,
        dtype: torch.dtype | None = None,
    ) -> EquiGraspFlow:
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
        if not isinstance(cfg, dict) or cfg.get("format") != FORMAT:
            raise ValueError(f"{cfg_path} is not an EquiGraspFlow config (format {FORMAT})")
        model = cls(EquiGraspFlowConfig.from_dict(cfg["config"]))
        try:
            state = load_file(str(w_path))
        except (SafetensorError, OSError) as exc:
            raise ValueError(f"corrupt weights file {w_path}: {exc}") from exc
        try:
            model.load_state_dict(state, strict=True)
        except RuntimeError as exc:
            raise ValueError(f"weights in {w_path} do not match its config: {exc}") from exc
        return model.to(device=device, dtype=dtype)
