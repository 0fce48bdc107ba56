"""The grasp evaluator: invariance under a joint rigid motion, its nearest-points crop,
save/load, and that it learns a rule that depends on where the hand is."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import roma
import torch

from equigrasp.core.evaluator import (
    EVALUATOR_CONFIG,
    GraspEvaluator,
    GraspEvaluatorConfig,
    has_evaluator,
)


def _poses(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    T = torch.eye(4, dtype=R.dtype).expand(*R.shape[:-2], 4, 4).clone()
    T[..., :3, :3], T[..., :3, 3] = R, t
    return T


def test_score_is_invariant_to_a_joint_rigid_motion_in_float64() -> None:
    torch.manual_seed(0)
    m = GraspEvaluator().double()
    P = torch.randn(2, 300, 3, dtype=torch.float64) * 0.05
    G = _poses(
        roma.random_rotmat((2, 40), dtype=torch.float64), torch.randn(2, 40, 3).double() * 0.05
    )
    for _ in range(3):
        A = _poses(roma.random_rotmat(dtype=torch.float64), torch.randn(3, dtype=torch.float64))
        moved = m(P @ A[:3, :3].T + A[:3, 3], A @ G)
        torch.testing.assert_close(moved, m(P, G), rtol=0, atol=1e-12)
    # a grasp moved alone (the cloud not) scores differently
    assert (m(P, A @ G) - m(P, G)).abs().max() > 1e-3


def test_only_the_points_nearest_the_hand_count() -> None:
    """Points beyond the ``points`` nearest the hand centre do not change the score."""
    torch.manual_seed(1)
    m = GraspEvaluator(GraspEvaluatorConfig(points=16)).double()
    near = torch.randn(1, 16, 3, dtype=torch.float64) * 0.01 + torch.tensor([0, 0, 0.07]).double()
    far = torch.randn(1, 50, 3, dtype=torch.float64) * 0.01 + 1.0
    G = torch.eye(4, dtype=torch.float64)[None, None]
    torch.testing.assert_close(m(torch.cat([near, far], 1), G), m(near, G), rtol=0, atol=0)
    assert (m(torch.cat([near[:, :8], far], 1), G) - m(near, G)).abs().item() > 1e-6


def test_save_load_round_trip_and_errors(tmp_path: Path) -> None:
    m = GraspEvaluator(GraspEvaluatorConfig(width=32))
    assert not has_evaluator(tmp_path)
    m.save_pretrained(tmp_path, metadata={"note": "x"})
    assert has_evaluator(tmp_path)
    back = GraspEvaluator.from_pretrained(tmp_path)
    P, G = torch.randn(200, 3) * 0.05, torch.eye(4).repeat(5, 1, 1)
    torch.testing.assert_close(back.score(P, G), m.score(P, G), rtol=0, atol=0)
    assert back.score(P, G[:0]).shape == (0,)
    assert back.config.min_score is None  # no default threshold unless one was chosen
    GraspEvaluator(GraspEvaluatorConfig(min_score=0.7)).save_pretrained(tmp_path / "t")
    assert GraspEvaluator.from_pretrained(tmp_path / "t").config.min_score == 0.7
    cfg = json.loads((tmp_path / "t" / EVALUATOR_CONFIG).read_text())
    cfg["config"]["min_score"] = 2.0
    (tmp_path / "t" / EVALUATOR_CONFIG).write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match=r"min_score must be a probability in \[0, 1\], got 2.0"):
        GraspEvaluator.from_pretrained(tmp_path / "t")
    (tmp_path / EVALUATOR_CONFIG).write_text("{")
    with pytest.raises(ValueError, match="corrupt grasp evaluator config"):
        GraspEvaluator.from_pretrained(tmp_path)
    with pytest.raises(FileNotFoundError, match="grasp evaluator file not found"):
        GraspEvaluator.from_pretrained(tmp_path / "none")


def test_learns_whether_the_fingers_hold_a_point() -> None:
    """A learning test: the label is whether a cloud point lies between the fingertips
    (a rule in the hand's frame); 300 steps take the held-out accuracy from chance to
    above 90%."""
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)

    def batch(n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        P = torch.rand(n, 64, 3, generator=gen) * 0.2 - 0.1
        R = roma.random_rotmat(n * 8, device=None).reshape(n, 8, 3, 3)
        t = torch.rand(n, 8, 3, generator=gen) * 0.2 - 0.1 - 0.1034 * R[..., 2]
        G = _poses(R, t)
        q = torch.einsum("bmji,bmnj->bmni", R, P[:, None] - t[:, :, None])
        inside = ((q[..., 0].abs() < 0.04) & (q[..., 1].abs() < 0.02)) & (
            (q[..., 2] - 0.1034).abs() < 0.02
        )
        return P, G, inside.any(-1).float()

    m = GraspEvaluator(GraspEvaluatorConfig(points=32, width=64))
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    P, G, y = batch(64)
    acc0 = ((m(P, G) > 0).float() == y).float().mean()
    for _ in range(300):
        Pb, Gb, yb = batch(16)
        loss = torch.nn.functional.binary_cross_entropy_with_logits(m(Pb, Gb), yb)
        opt.zero_grad()
        loss.backward()
        opt.step()
    acc = ((m(P, G) > 0).float() == y).float().mean()
    assert 0.2 < y.mean() < 0.8
    assert acc > 0.9 and acc > acc0 + 0.2


def test_refine_moves_grasps_exactly_with_the_cloud_in_float64() -> None:
    """Refined grasps of a moved cloud are the moved refined grasps (the steps are taken in
    the grasps' own frames on an invariant score), to float64 rounding."""
    torch.manual_seed(2)
    f = torch.float64
    m = GraspEvaluator().double()
    P = torch.randn(300, 3, dtype=f) * 0.05
    G = _poses(roma.random_rotmat(40, dtype=f), torch.randn(40, 3, dtype=f) * 0.05)
    out, logit = m.refine(P, G, steps=4)
    assert (out - G).abs().max() > 1e-4  # the grasps moved
    for _ in range(3):
        A = _poses(roma.random_rotmat(dtype=f), torch.randn(3, dtype=f))
        moved, moved_logit = m.refine(P @ A[:3, :3].T + A[:3, 3], A @ G, steps=4)
        torch.testing.assert_close(moved, A @ out, rtol=0, atol=1e-12)
        torch.testing.assert_close(moved_logit, logit, rtol=0, atol=1e-12)


def test_refine_never_lowers_a_score_and_stays_within_its_steps() -> None:
    """Each grasp keeps its best scored iterate (the start included): no score falls, none
    moves more than steps x (translation, rotation), the rotations stay rotations, the dtype
    is kept, and 0 steps change nothing; most grasps gain (the steps go uphill)."""
    torch.manual_seed(3)
    m = GraspEvaluator()
    P = torch.randn(400, 3) * 0.04
    G = _poses(roma.random_rotmat(64, dtype=torch.float64), torch.randn(64, 3).double() * 0.04)
    start = m.score(P, G)
    out, logit = m.refine(P, G, steps=5, translation=0.002, rotation=0.03, chunk=16)
    assert out.dtype == torch.float64 and logit.shape == (64,)
    torch.testing.assert_close(logit, m.score(P, out), rtol=0, atol=1e-5)
    assert (logit >= start - 1e-6).all() and (logit > start + 1e-3).float().mean() > 0.5
    rel = torch.linalg.inv(G) @ out  # the motion in each grasp's frame
    assert rel[:, :3, 3].norm(dim=1).max() <= 5 * 0.002 + 1e-9
    angle = roma.rotmat_to_rotvec(rel[:, :3, :3]).norm(dim=1)
    assert angle.max() <= 5 * 0.03 + 1e-6
    eye = torch.eye(3, dtype=torch.float64)
    torch.testing.assert_close(out[:, :3, :3].mT @ out[:, :3, :3], eye.expand(64, 3, 3))
    same, same_logit = m.refine(P, G, steps=0)
    torch.testing.assert_close(same, G, rtol=0, atol=0)
    torch.testing.assert_close(same_logit, start, rtol=0, atol=0)
    empty, empty_logit = m.refine(P, G[:0])
    assert empty.shape == (0, 4, 4) and empty_logit.shape == (0,)
