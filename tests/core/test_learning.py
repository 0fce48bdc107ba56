"""A small model learns a tiny conditional grasp task on CPU within a minute.

The task: an asymmetric object (a bar with a side nub) in random rigid poses, whose
ground-truth grasps are four tight modes fixed to the object. The EMD (exact assignment,
SE(3) distance in radians and metres) between generated and ground-truth grasps must drop
at least 3x from the untrained to the trained model, on rotated copies never seen in
training. It must do so with either training precision (``full``: float32; ``bf16``: the bfloat16
fast path of :mod:`equigrasp.core.fast`); the model is evaluated in float32 either way.
"""

from __future__ import annotations

import pytest
import torch
from scipy.optimize import linear_sum_assignment

from equigrasp import EquiGraspFlow, EquiGraspFlowConfig
from equigrasp.core.lie import random_rotations, se3_distance, so3_exp, to_homogeneous

D = torch.float32
MODES = 4
PER_MODE = 8
STEPS = 500


def _object(g: torch.Generator) -> torch.Tensor:
    bar = (torch.rand(96, 3, generator=g) - 0.5) * torch.tensor([0.12, 0.03, 0.02])
    nub = (torch.rand(32, 3, generator=g) - 0.5) * torch.tensor([0.02, 0.03, 0.02])
    nub = nub + torch.tensor([0.04, 0.03, 0.0])
    return torch.cat((bar, nub))


def _grasps(g: torch.Generator) -> torch.Tensor:
    axes = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 1.6], [1.5, 0.0, 0.0], [0.0, 2.2, 0.7]])
    centers = torch.tensor(
        [[-0.04, 0.0, 0.1], [0.0, 0.0, -0.1], [0.04, 0.1, 0.0], [0.0, -0.1, 0.0]]
    )
    R = so3_exp(
        axes.repeat_interleave(PER_MODE, 0) + 0.02 * torch.randn(MODES * PER_MODE, 3, generator=g)
    )
    x = centers.repeat_interleave(PER_MODE, 0) + 0.002 * torch.randn(
        MODES * PER_MODE, 3, generator=g
    )
    return to_homogeneous(R, x)


def _move(points: torch.Tensor, grasps: torch.Tensor, g: torch.Generator):
    R = random_rotations(dtype=D, generator=g)
    x = 0.3 * torch.randn(3, generator=g)
    return points @ R.T + x, to_homogeneous(R, x) @ grasps


def _emd(a: torch.Tensor, b: torch.Tensor) -> float:
    cost = se3_distance(a[:, None].double(), b[None].double()).numpy()
    r, c = linear_sum_assignment(cost)
    return float(cost[r, c].mean())


def _evaluate(model: EquiGraspFlow, points: torch.Tensor, grasps: torch.Tensor) -> float:
    g = torch.Generator().manual_seed(123)
    scores = []
    for _ in range(4):
        P, G = _move(points, grasps, g)
        out = model.sample(P, len(G), guidance=1.5, generator=g)
        scores.append(_emd(out, G))
    return sum(scores) / len(scores)


@pytest.mark.parametrize("precision", ["full", "bf16"])
def test_small_model_learns_grasp_modes(precision: str) -> None:
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    points, grasps = _object(g), _grasps(g)
    cfg = EquiGraspFlowConfig(
        encoder_widths=(8, 8, 8, 8, 8), z_channels=16, k=16, field_hidden=(64, 64, 64)
    )
    model = EquiGraspFlow(cfg)
    before = _evaluate(model, points, grasps)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    # A fixed number of steps (not a time limit) keeps the test deterministic; they take
    # ~20-30 s on the 2-core CPU.
    for _ in range(STEPS):
        batch = [_move(points, grasps, g) for _ in range(8)]
        loss = model.loss(
            torch.stack([b[0] for b in batch]),
            [b[1] for b in batch],
            generator=g,
            precision=precision,
        )
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = _evaluate(model, points, grasps)
    print(f"EMD untrained {before:.3f} trained {after:.3f} ({precision})")
    assert after * 3 <= before, (before, after)
