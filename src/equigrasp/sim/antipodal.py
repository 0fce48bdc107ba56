"""Antipodal grasp candidates for labelling, with a cheap collision pre-filter.

Sampling (ACRONYM-style):

1. draw surface points ``p`` with their outward normals ``n`` (area-weighted);
2. the closing axis ``a`` is ``-n`` tilted by a random angle inside a cone of half-angle
   ``cone_deg`` (friction-cone sized, so candidates are diverse but mostly antipodal);
3. cast a ray from just inside ``p`` along ``a``: its first hit ``q`` is the opposite
   surface; keep the pair if the width ``|q - p| <= max_width`` and the normal at ``q``
   lies within ``cone_deg`` of ``a``;
4. grasp frame: x = ``a`` (closing), z (approach) at a random angle about ``a``, the point
   ``(0, 0, depth)`` of the gripper frame at the middle of ``p`` and ``q`` with ``depth``
   uniform in ``depth_range`` (on the finger pads, which span z = 0.0585-0.1122);
5. pre-filter: reject a candidate if any of dense surface samples of the object lies in
   the palm or finger boxes at the open pose (grown by ``margin``), or if a box centre lies
   inside the object. This removes most of what the simulator would reject as an initial
   collision for a tiny fraction of a simulation's cost.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import trimesh

from equigrasp import gripper as gr
from equigrasp.data.convex import validate_mesh

__all__ = ["AntipodalConfig", "CandidateSet", "prefilter", "sample_antipodal", "surface_points"]


@dataclass(frozen=True)
class AntipodalConfig:
    """Settings of :func:`sample_antipodal`.

    Attributes:
        max_width: largest contact-to-contact width accepted (m); the opening is 0.08 and
            the difference is left as clearance on both sides.
        cone_deg: half-angle of the closing-axis tilt and of the antipodal test (deg).
        depth_range: z of the contact midpoint in the gripper frame (m).
        rotations_per_pair: grasps drawn per contact pair (random angles about the axis).
        margin: growth of the gripper boxes in the pre-filter (m).
        point_spacing: mean spacing of the surface samples of the pre-filter (m).
        max_points: cap on the number of those samples.
        batch: contact points drawn per round.
        max_rounds: rounds of :func:`sample_antipodal` before giving up (mugs pass the
            pre-filter ~2.5% of the time and need ~60 rounds for 800 candidates).
    """

    max_width: float = 0.078
    cone_deg: float = 15.0
    depth_range: tuple[float, float] = (0.080, 0.108)
    rotations_per_pair: int = 2
    margin: float = 0.001
    point_spacing: float = 0.002
    max_points: int = 60000
    batch: int = 1024
    max_rounds: int = 200


@dataclass
class CandidateSet:
    """Candidate grasps and the sampling statistics.

    Attributes:
        grasps: (N, 4, 4) candidate poses (object frame).
        widths: (N,) contact-to-contact widths (m).
        n_drawn: surface points drawn.
        n_pairs: antipodal contact pairs found.
        n_raw: candidate poses built (before the pre-filter).
        n_filtered_out: candidates rejected by the pre-filter.
    """

    grasps: np.ndarray
    widths: np.ndarray
    n_drawn: int = 0
    n_pairs: int = 0
    n_raw: int = 0
    n_filtered_out: int = 0
    stats: dict[str, Any] = field(default_factory=dict)

    @property
    def prefilter_pass_rate(self) -> float:
        """Fraction of the raw candidates that passed the pre-filter."""
        return 1.0 - self.n_filtered_out / self.n_raw if self.n_raw else float("nan")

    def sampling_stats(self) -> dict[str, float]:
        """The sampling counts as the labellers' statistics files store them."""
        return {
            "points_drawn": self.n_drawn,
            "antipodal_pairs": self.n_pairs,
            "raw_candidates": self.n_raw,
            "prefilter_rejected": self.n_filtered_out,
            "prefilter_pass_rate": self.prefilter_pass_rate,
        }


def surface_points(
    mesh: trimesh.Trimesh, spacing: float = 0.002, max_points: int = 60000, seed: int = 0
) -> np.ndarray:
    """Surface samples, about one per ``spacing**2`` of area, plus the mesh vertices.

    Returns:
        (N, 3) float64 points.
    """
    n = int(np.clip(mesh.area / spacing**2, 1000, max_points))
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.concatenate([np.asarray(pts, dtype=np.float64), mesh.vertices])


def prefilter(
    mesh: trimesh.Trimesh,
    grasps: np.ndarray,
    points: np.ndarray | None = None,
    margin: float = 0.001,
    spacing: float = 0.002,
    max_points: int = 60000,
) -> np.ndarray:
    """Cheap open-pose collision test of grasps (G, 4, 4) against a mesh.

    Returns:
        (G,) bool, True where the grasp passes (no surface sample inside a gripper box and
        no box centre inside the object).
    """
    T = np.asarray(grasps, dtype=np.float64)
    if len(T) == 0:
        return np.zeros(0, dtype=bool)
    if points is None:
        points = surface_points(mesh, spacing, max_points)
    # Coarse-to-fine: a random subset rejects most colliding candidates cheaply; the
    # survivors are tested against all points (same result as testing all points at once).
    ok = np.ones(len(T), dtype=bool)
    rng = np.random.default_rng(0)
    for n_sub in (1000, 5000):
        if n_sub >= len(points):
            break
        sub = points[rng.choice(len(points), n_sub, replace=False)]
        idx = np.flatnonzero(ok)
        ok[idx[gr.points_in_gripper(sub, T[idx], margin=margin) > 0]] = False
    idx = np.flatnonzero(ok)
    if len(idx):
        ok[idx[gr.points_in_gripper(points, T[idx], margin=margin) > 0]] = False
    if ok.any():
        centres = np.stack([b.center for b in gr.collision_boxes()])  # (3, 3)
        idx = np.flatnonzero(ok)
        world = np.einsum("gij,bj->gbi", T[idx, :3, :3], centres) + T[idx, None, :3, 3]
        inside = mesh.contains(world.reshape(-1, 3)).reshape(len(idx), -1).any(axis=1)
        ok[idx[inside]] = False
    return ok


def _perp_basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (N, 3) orthogonal to each unit vector in ``a`` (N, 3) and each other."""
    helper = np.where(np.abs(a[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    u = np.cross(a, helper)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(a, u)
    return u, v


def _tilt(d: np.ndarray, max_angle: float, rng: np.random.Generator) -> np.ndarray:
    """Random unit vectors within ``max_angle`` (rad) of each row of ``d`` (N, 3),
    uniform over the spherical cap."""
    n = len(d)
    cos_t = 1.0 - rng.random(n) * (1.0 - np.cos(max_angle))
    sin_t = np.sqrt(np.clip(1.0 - cos_t**2, 0.0, None))
    phi = rng.random(n) * 2 * np.pi
    u, v = _perp_basis(d)
    side = np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v
    out = cos_t[:, None] * d + sin_t[:, None] * side
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def _draw_round(
    mesh: trimesh.Trimesh, cfg: AntipodalConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, int]:
    """One round: (K, 4, 4) raw candidates, (K,) widths, number of antipodal pairs."""
    n = cfg.batch
    p, fidx = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(2**31)))
    p = np.asarray(p, dtype=np.float64)
    normals = mesh.face_normals[fidx]
    cone = np.deg2rad(cfg.cone_deg)
    a = _tilt(-normals, cone, rng)
    eps = 1e-6
    origins = p - eps * normals
    locs, ray_idx, tri_idx = mesh.ray.intersects_location(origins, a, multiple_hits=False)
    if len(ray_idx) == 0:
        return np.zeros((0, 4, 4)), np.zeros(0), 0
    pa = p[ray_idx]
    aa = a[ray_idx]
    w = np.einsum("ij,ij->i", locs - pa, aa)
    nq = mesh.face_normals[tri_idx]
    good = (w > 1e-4) & (w <= cfg.max_width) & (np.einsum("ij,ij->i", nq, aa) >= np.cos(cone))
    pa, aa, q, w = pa[good], aa[good], locs[good], w[good]
    n_pairs = len(w)
    if n_pairs == 0:
        return np.zeros((0, 4, 4)), np.zeros(0), 0
    k = cfg.rotations_per_pair
    pa, aa, q, w = (np.repeat(x, k, axis=0) for x in (pa, aa, q, w))
    m = len(w)
    # Random sign of the closing axis (the gripper is symmetric, the labels need not be).
    sign = np.where(rng.random(m) < 0.5, 1.0, -1.0)[:, None]
    x = aa * sign
    u, v = _perp_basis(x)
    phi = rng.random(m) * 2 * np.pi
    z = np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v
    y = np.cross(z, x)
    depth = rng.uniform(cfg.depth_range[0], cfg.depth_range[1], m)
    centre = (pa + q) / 2.0
    T = np.tile(np.eye(4), (m, 1, 1))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2] = x, y, z
    T[:, :3, 3] = centre - depth[:, None] * z
    return T, w, n_pairs


def sample_antipodal(
    mesh: trimesh.Trimesh,
    n: int,
    seed: int | np.random.Generator | None = 0,
    config: AntipodalConfig | None = None,
    use_prefilter: bool = True,
) -> CandidateSet:
    """Sample ``n`` antipodal candidate grasps on a watertight mesh.

    Args:
        mesh: watertight object surface (object frame, metres).
        n: number of candidates wanted.
        seed: RNG seed or generator (deterministic for a given seed).
        config: :class:`AntipodalConfig`.
        use_prefilter: apply the open-pose collision pre-filter (disable to measure it).

    Returns:
        :class:`CandidateSet` with up to ``n`` grasps (fewer if ``max_rounds`` ran out).
    """
    validate_mesh(mesh, need_watertight=True)
    if n < 0:
        raise ValueError("n must be >= 0")
    cfg = config or AntipodalConfig()
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    points = surface_points(mesh, cfg.point_spacing, cfg.max_points, int(rng.integers(2**31)))
    grasps: list[np.ndarray] = []
    widths: list[np.ndarray] = []
    have = 0
    drawn = pairs = raw = rejected = 0
    for _ in range(cfg.max_rounds):
        if have >= n:
            break
        T, w, npairs = _draw_round(mesh, cfg, rng)
        drawn += cfg.batch
        pairs += npairs
        raw += len(T)
        if use_prefilter and len(T):
            ok = prefilter(mesh, T, points, margin=cfg.margin)
            rejected += int(np.count_nonzero(~ok))
            T, w = T[ok], w[ok]
        grasps.append(T)
        widths.append(w)
        have += len(T)
    G = np.concatenate(grasps)[:n] if grasps else np.zeros((0, 4, 4))
    W = np.concatenate(widths)[:n] if widths else np.zeros(0)
    return CandidateSet(G, W, drawn, pairs, raw, rejected)
