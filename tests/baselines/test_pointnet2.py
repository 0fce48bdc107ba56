"""PointNet++ in torch: FPS and ball query against brute force, the backbone against a
concatenate-then-multiply reference of PointNet++."""

from __future__ import annotations

import pytest
import torch

from equigrasp.baselines.pointnet2 import (
    PointNet2Backbone,
    SetAbstraction,
    ball_query,
    farthest_point_sample,
    gather_points,
)

D = torch.float64


def _d2(a: list[float], b: list[float]) -> float:
    dx, dy, dz = a[0] - b[0], a[1] - b[1], a[2] - b[2]
    return dx * dx + dy * dy + dz * dz


def _fps_brute(points: list[list[float]], npoint: int, start: int) -> list[int]:
    """Greedy FPS from scratch: each step the point farthest from all chosen (first on ties)."""
    chosen = [start]
    while len(chosen) < npoint:
        best, best_d = -1, -1.0
        for j, p in enumerate(points):
            d = min(_d2(p, points[c]) for c in chosen)
            if d > best_d:
                best, best_d = j, d
        chosen.append(best)
    return chosen


def _ball_brute(points: list[list[float]], centre: list[float], r: float, k: int) -> list[int]:
    found = [j for j, p in enumerate(points) if _d2(centre, p) < r * r][:k]
    if not found:
        return [0] * k
    return found + [found[0]] * (k - len(found))


@pytest.mark.parametrize("start", [0, 7, 63])
def test_fps_matches_brute_force(start: int) -> None:
    g = torch.Generator().manual_seed(start)
    xyz = torch.randn(3, 64, 3, dtype=D, generator=g) * torch.tensor([0.1, 0.05, 0.02], dtype=D)
    idx = farthest_point_sample(xyz, 20, start=start)
    assert idx.shape == (3, 20) and idx.dtype == torch.long
    for b in range(3):
        assert idx[b].tolist() == _fps_brute(xyz[b].tolist(), 20, start)


def test_fps_per_cloud_start_and_ties() -> None:
    # a 4 x 4 x 2 integer grid: many exact distance ties, broken by the lowest index
    grid = torch.stack(
        torch.meshgrid(torch.arange(4.0), torch.arange(4.0), torch.arange(2.0), indexing="ij"), -1
    ).reshape(1, -1, 3)
    xyz = torch.cat((grid, grid.flip(1)), 0).to(D)
    starts = torch.tensor([5, 0])
    idx = farthest_point_sample(xyz, 12, start=starts)
    for b in range(2):
        assert idx[b].tolist() == _fps_brute(xyz[b].tolist(), 12, int(starts[b]))
    assert len(set(idx[0].tolist())) == 12


def test_fps_bad_input() -> None:
    xyz = torch.zeros(1, 5, 3)
    with pytest.raises(ValueError, match="npoint"):
        farthest_point_sample(xyz, 6)
    with pytest.raises(ValueError, match="start"):
        farthest_point_sample(xyz, 2, start=5)
    with pytest.raises(ValueError, match=r"\(B, N, 3\)"):
        farthest_point_sample(torch.zeros(5, 3), 2)


def test_ball_query_matches_brute_force() -> None:
    g = torch.Generator().manual_seed(0)
    xyz = torch.rand(2, 200, 3, dtype=D, generator=g) * 0.1
    centres = torch.cat(
        (
            gather_points(xyz, farthest_point_sample(xyz, 16)),
            torch.full((2, 1, 3), 5.0, dtype=D),  # no neighbours: index 0 everywhere
        ),
        1,
    )
    for radius, k in [(0.02, 8), (0.03, 64), (0.2, 16)]:
        idx = ball_query(xyz, centres, radius, k)
        assert idx.shape == (2, 17, k)
        for b in range(2):
            pts = xyz[b].tolist()
            for s in range(17):
                assert idx[b, s].tolist() == _ball_brute(pts, centres[b, s].tolist(), radius, k)
    # some centres are padded (fewer than 64 neighbours within 3 cm), some are full
    counts = (torch.cdist(centres[:, :16], xyz) < 0.03).sum(-1)
    assert bool((counts < 64).any()) and bool((counts > 8).any())


def test_ball_query_nsample_above_point_count() -> None:
    xyz = torch.tensor([[[0.0, 0, 0], [0.01, 0, 0], [1.0, 0, 0]]], dtype=D)
    idx = ball_query(xyz, xyz[:, :1], 0.1, 5)
    assert idx.tolist() == [[[0, 1, 0, 0, 0]]]


def _mlp_reference(sa: SetAbstraction, x: torch.Tensor) -> torch.Tensor:
    """The shared MLP as PointNet++ writes it: Linear -> BatchNorm -> ReLU on concatenated
    input channels."""
    for lin, bn in zip(sa.mlp.linears, sa.mlp.norms, strict=True):
        y = lin(x)
        x = torch.relu(bn(y.reshape(-1, y.shape[-1])).reshape(y.shape))
    return x


def _backbone_reference(
    net: PointNet2Backbone, xyz: torch.Tensor, extra: torch.Tensor, rows: torch.Tensor
) -> torch.Tensor:
    """Per-sample point features ``[xyz, extra]``, grouped with relative xyz concatenated in
    front, then the MLPs (no decomposition of the first layer)."""
    pts = xyz[rows]  # (P, N, 3)
    feats = torch.cat((pts, extra.unsqueeze(1).expand(-1, pts.shape[1], -1)), -1)
    (c1, i1), (c2, i2) = net.geometry(xyz)
    c1, i1, c2, i2 = c1[rows], i1[rows], c2[rows], i2[rows]
    g = torch.cat((gather_points(pts, i1) - c1.unsqueeze(2), gather_points(feats, i1)), -1)
    f1 = _mlp_reference(net.sa1, g).amax(2)
    g = torch.cat((gather_points(c1, i2) - c2.unsqueeze(2), gather_points(f1, i2)), -1)
    f2 = _mlp_reference(net.sa2, g).amax(2)
    f3 = _mlp_reference(net.sa3, torch.cat((c2, f2), -1)).amax(1)
    return net.fc(f3)


@pytest.mark.parametrize("train", [True, False])
def test_backbone_matches_concatenating_reference(train: bool) -> None:
    torch.manual_seed(0)
    net = PointNet2Backbone(
        5,
        npoint=(16, 8),
        radius=(0.03, 0.06),
        nsample=(8, 12),
        sa_widths=((8, 8, 16), (16, 16, 24), (24, 24, 32)),
        fc_widths=(40, 48),
    ).to(D)
    for m in net.modules():  # non-trivial BatchNorm statistics and affine parameters
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.uniform_(-0.1, 0.1)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.1, 0.1)
    net.train(train)
    g = torch.Generator().manual_seed(1)
    xyz = torch.rand(3, 100, 3, dtype=D, generator=g) * 0.1
    rows = torch.tensor([0, 0, 2, 1, 2, 2])
    extra = torch.randn(6, 5, dtype=D, generator=g)
    extra.requires_grad_(True)
    out = net(xyz, extra, rows)
    ref = _backbone_reference(net, xyz, extra, rows)
    assert out.shape == (6, 48)
    torch.testing.assert_close(out, ref, rtol=1e-10, atol=1e-12)
    # the same gradients: the max-pool's arg-max backward against amax's shared one, with
    # ball-query padding (repeated points) in the groups
    (_, i1), _ = net.geometry(xyz)
    assert bool((i1[..., 1:] == i1[..., :1]).any()), "no padded group: the check is idle"
    w = torch.randn(out.shape, dtype=D, generator=g)
    params = [extra, *net.parameters()]
    got = torch.autograd.grad((out * w).sum(), params)
    want = torch.autograd.grad((ref * w).sum(), params)
    for a, b in zip(got, want, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-12)
    # one cloud (the broadcast path) against the same reference
    one = torch.zeros(4, dtype=torch.long)
    torch.testing.assert_close(
        net(xyz[:1], extra[:4], one), _backbone_reference(net, xyz[:1], extra[:4], one)
    )


def test_set_abstraction_arguments() -> None:
    with pytest.raises(ValueError, match="npoint, radius and nsample"):
        SetAbstraction(3, (8,), npoint=4)
