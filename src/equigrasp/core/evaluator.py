"""A learned grasp evaluator: the success logit of a grasp on a (partial) cloud.

The classifier sees the ``points`` cloud points nearest the hand in the grasp's own frame,
``q = R^T (p - t)`` for grasp ``(R, t)``, and runs a PointNet on them (a shared MLP
3-64-``width``-``width``, max pool over the points, an MLP ``width``-64-1). Its score is
therefore exactly invariant when the cloud and the grasp move together by any rigid motion:
it ranks an equivariant model's grasps without breaking their equivariance. It is trained
on simulated outcomes of a model's own grasps (``experiments/evaluator.py``), so it scores
that model's draws, as 6-DOF GraspNet's evaluator scores its sampler's.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

EVALUATOR_FORMAT = "equigrasp-evaluator-1"
EVALUATOR_CONFIG = "evaluator.json"
EVALUATOR_WEIGHTS = "evaluator.safetensors"


@dataclass(frozen=True)
class GraspEvaluatorConfig:
    """Sizes of :class:`GraspEvaluator`, and the score it is trusted at.

    Attributes:
        points: cloud points per grasp, the nearest to ``center_z`` on the approach axis.
        center_z: where "nearest the hand" is measured from (m, along the grasp's z from its
            origin; the fingertips' centre is at 0.1034).
        width: the per-point feature width.
        scale: positions are multiplied by this before the MLP (1/m).
        min_score: the success probability under which ``GraspGenerator.predict`` drops a
            grasp by default (its ``min_score="auto"``), chosen for this evaluator on
            validation objects; ``None``: no such default.
    """

    points: int = 128
    center_z: float = 0.07
    width: int = 96
    scale: float = 10.0
    min_score: float | None = None


class GraspEvaluator(nn.Module):
    """Success logits ``(B, M)`` of grasps ``(B, M, 4, 4)`` on clouds ``(B, N, 3)``."""

    def __init__(self, config: GraspEvaluatorConfig | None = None) -> None:
        super().__init__()
        self.config = config or GraspEvaluatorConfig()
        w = self.config.width
        self.point = nn.Sequential(
            nn.Linear(3, 64), nn.ReLU(), nn.Linear(64, w), nn.ReLU(), nn.Linear(w, w)
        )
        self.head = nn.Sequential(nn.ReLU(), nn.Linear(w, 64), nn.ReLU(), nn.Linear(64, 1))

    def forward(self, points: torch.Tensor, grasps: torch.Tensor) -> torch.Tensor:
        """Logits ``(B, M)``; ``points (B, N, 3)``, ``grasps (B, M, 4, 4)``, same frame."""
        R, t = grasps[..., :3, :3], grasps[..., :3, 3]  # (B, M, 3, 3), (B, M, 3)
        center = t + self.config.center_z * R[..., 2]  # (B, M, 3)
        k = min(self.config.points, points.shape[1])
        near = torch.cdist(center, points).topk(k, dim=-1, largest=False).indices  # (B, M, k)
        p = torch.gather(
            points[:, None].expand(-1, near.shape[1], -1, -1),
            2,
            near[..., None].expand(-1, -1, -1, 3),
        )  # (B, M, k, 3)
        q = torch.einsum("bmji,bmnj->bmni", R, p - t[:, :, None])  # R^T (p - t)
        f = self.point(q * self.config.scale).amax(dim=2)  # (B, M, width)
        return self.head(f)[..., 0]

    @torch.no_grad()
    def score(self, points: torch.Tensor, grasps: torch.Tensor, chunk: int = 1024) -> torch.Tensor:
        """Logits ``(M,)`` of grasps ``(M, 4, 4)`` on one cloud ``(N, 3)``, in chunks of
        ``chunk`` grasps; ``torch.sigmoid`` of them is the predicted success probability."""
        ref = next(self.parameters())
        pts = points.to(ref)[None]
        out = [
            self(pts, grasps[s : s + chunk].to(ref)[None])[0] for s in range(0, len(grasps), chunk)
        ]
        return torch.cat(out) if out else torch.zeros(0, dtype=ref.dtype, device=ref.device)

    def refine(
        self,
        points: torch.Tensor,
        grasps: torch.Tensor,
        steps: int = 4,
        translation: float = 0.001,
        rotation: float = 0.0175,
        chunk: int = 1024,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Grasps ``(M, 4, 4)`` on one cloud ``(N, 3)`` moved uphill on their logit.

        Each of ``steps`` steps moves every grasp in its own frame, ``g <- g (R(w), v)``,
        by ``translation`` m along the logit's gradient in ``v`` and ``rotation`` rad about
        its gradient in ``w`` (both at ``(w, v) = 0``, normalised to those lengths); of the
        start and the ``steps`` iterates, each grasp keeps the one scored highest, so no grasp
        is scored lower than it came and none moves more than ``steps * translation`` m or
        ``steps * rotation`` rad. The logit is invariant under a rigid motion of cloud and
        grasps together and the steps are taken in the grasps' own frames, so the refined
        grasps move exactly with the cloud. Returns the grasps ``(M, 4, 4)`` (dtype of
        ``grasps``) and their logits ``(M,)``."""
        from equigrasp.core.lie import so3_exp, to_homogeneous

        ref = next(self.parameters())
        pts = points.to(ref)[None]
        n = max(0, int(steps))
        out_g, out_s = [], []
        for s in range(0, len(grasps), chunk):
            g = grasps[s : s + chunk].to(ref.device)  # kept in its own dtype
            best_g, best_s = g.clone(), None
            for k in range(n + 1):
                # one pass gives the logit at g (the step at xi = 0 is the identity) and,
                # but after the last step, its gradient in g's own frame
                xi = torch.zeros(len(g), 6, dtype=ref.dtype, device=ref.device)
                last = k == n
                xi.requires_grad_(not last)
                with torch.enable_grad() if not last else torch.no_grad():
                    step = to_homogeneous(so3_exp(xi[:, 3:]), xi[:, :3])  # (m, 4, 4)
                    logit = self(pts, (g.to(ref) @ step)[None])[0]
                    grad = None if last else torch.autograd.grad(logit.sum(), xi)[0]
                logit = logit.detach()
                if best_s is None:
                    best_s = logit
                else:
                    up = logit > best_s
                    best_s = torch.where(up, logit, best_s)
                    best_g[up] = g[up]
                if grad is None:
                    break
                grad = grad.to(g.dtype)
                v, w = grad[:, :3], grad[:, 3:]
                move = to_homogeneous(
                    so3_exp(rotation * w / w.norm(dim=1, keepdim=True).clamp_min(1e-30)),
                    translation * v / v.norm(dim=1, keepdim=True).clamp_min(1e-30),
                )
                g = g @ move
            out_g.append(best_g)
            out_s.append(best_s)
        if not out_g:
            return grasps.clone(), torch.zeros(0, dtype=ref.dtype, device=ref.device)
        return torch.cat(out_g).to(grasps.device), torch.cat(out_s)

    def save_pretrained(
        self, directory: str | Path, metadata: dict[str, Any] | None = None
    ) -> Path:
        """Write ``evaluator.json`` and ``evaluator.safetensors`` into ``directory`` (beside
        a model's own files), the weights first, each under a temporary name then renamed."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        mask = os.umask(0)
        os.umask(mask)
        state = {k: v.detach().contiguous().cpu().float() for k, v in self.state_dict().items()}
        tmpw, tmpc = d / (EVALUATOR_WEIGHTS + ".tmp"), d / (EVALUATOR_CONFIG + ".tmp")
        save_file(state, str(tmpw), metadata={"format": EVALUATOR_FORMAT})
        cfg = {
            "format": EVALUATOR_FORMAT,
            "config": asdict(self.config),
            "metadata": metadata or {},
        }
        tmpc.write_text(json.dumps(cfg, indent=1))
        for t in (tmpw, tmpc):
            os.chmod(t, 0o666 & ~mask)
        tmpw.replace(d / EVALUATOR_WEIGHTS)
        tmpc.replace(d / EVALUATOR_CONFIG)
        return d

    @classmethod
    def from_pretrained(
        cls, directory: str | Path, dtype: torch.dtype | None = None
    ) -> GraspEvaluator:
        """Load an evaluator written by :meth:`save_pretrained` (in eval mode)."""
        d = Path(directory)
        cfg_path, w_path = d / EVALUATOR_CONFIG, d / EVALUATOR_WEIGHTS
        for f in (cfg_path, w_path):
            if not f.is_file():
                raise FileNotFoundError(f"grasp evaluator file not found: {f}")
        try:
            cfg = json.loads(cfg_path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"corrupt grasp evaluator config {cfg_path}: {exc}") from exc
        if not isinstance(cfg, dict) or cfg.get("format") != EVALUATOR_FORMAT:
            raise ValueError(f"{cfg_path} is not a grasp evaluator config ({EVALUATOR_FORMAT})")
        model = cls(GraspEvaluatorConfig(**cfg["config"]))
        low = model.config.min_score
        ok = isinstance(low, (int, float)) and not isinstance(low, bool) and 0.0 <= low <= 1.0
        if low is not None and not ok:
            raise ValueError(f"{cfg_path}: min_score must be a probability in [0, 1], got {low!r}")
        try:
            model.load_state_dict(load_file(str(w_path)), strict=True)
        except (SafetensorError, OSError, RuntimeError) as exc:
            raise ValueError(f"bad grasp evaluator weights {w_path}: {exc}") from exc
        return model.to(dtype=dtype).eval()


def has_evaluator(directory: str | Path) -> bool:
    """Whether a model folder holds a grasp evaluator."""
    return (Path(directory) / EVALUATOR_WEIGHTS).is_file()
