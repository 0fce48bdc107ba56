"""Analytic antipodal grasps: a small, cheap, *unsimulated* grasp set for any watertight mesh.

This lets datasets, training loops and metrics be exercised before (or without) the MuJoCo
labeller of :mod:`equigrasp.sim`. It is a geometric heuristic, not ground truth:

1. sample surface points ``p`` with outward normals ``n``;
2. cast a ray from ``p`` along ``-n`` through the object; its exit ``q`` must have a normal
   within ``friction_deg`` of ``-n`` (an antipodal pair) and ``|q - p| < max_width``;
3. the grasp centre is ``(p + q)/2`` (the Panda grasp centre, ``(0, 0, 0.1034)`` in the
   gripper frame), the closing axis ``x`` is along ``q - p``, the approach ``z`` is a random
   direction perpendicular to ``x``;
4. grasps whose palm or (fully open) fingers contain object surface points, or whose palm
   or finger centre is inside the object, are rejected.

Gripper frame as in ACRONYM (+z approach, x closing, origin at the hand base); boxes from
:mod:`equigrasp.gripper`.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import trimesh

from equigrasp.data.acronym import GraspRecord
from equigrasp.data.objects import CATEGORIES, ProceduralObject, make_object
from equigrasp.data.rotations import as_generator

__all__ = [
    "FINGER_BOX",
    "GRASP_DEPTH",
    "MAX_OPENING",
    "PALM_BOX",
    "antipodal_grasps",
    "gripper_collides",
    "synthetic_record",
    "synthetic_records",
]

#: Distance from the hand base to the grasp centre between the finger pads (metres).
GRASP_DEPTH = 0.1034
#: Maximum finger opening (metres).
MAX_OPENING = 0.08
#: Palm box ``(lo, hi)`` in the gripper frame (metres).
PALM_BOX = (np.array([-0.1004, -0.0316, -0.0259]), np.array([0.1040, 0.0316, 0.066]))
#: The +x finger at full opening ``(lo, hi)``; the other finger is its mirror in ``x``.
FINGER_BOX = (np.array([0.0399, -0.0105, 0.0585]), np.array([0.0664, 0.0105, 0.1122]))


def gripper_collides(
    grasps: np.ndarray, surface_points: np.ndarray, mesh: trimesh.Trimesh | None = None
) -> np.ndarray:
    """Which open-gripper poses ``(G, 4, 4)`` hit the object: boolean ``(G,)``.

    A pose collides when a surface point ``(M, 3)`` lies in the palm or a finger box, or
    (with ``mesh``) when the palm or a finger centre is inside the mesh.
    """
    G = len(grasps)
    R, t = grasps[:, :3, :3], grasps[:, :3, 3]
    # local coordinates R^T (s - t) of every point in every grasp frame, as one matmul
    rot = surface_points @ R.transpose(1, 0, 2).reshape(3, 3 * G)  # (M, 3G): s . R[:, :, k]
    off = np.einsum("gi,gik->gk", t, R).reshape(1, 3 * G)
    local = (rot - off).reshape(-1, G, 3)
    lx, ly, lz = local[..., 0], local[..., 1], local[..., 2]
    (p_lo, p_hi), (f_lo, f_hi) = PALM_BOX, FINGER_BOX
    palm = (lx >= p_lo[0]) & (lx <= p_hi[0]) & (ly >= p_lo[1]) & (ly <= p_hi[1])
    palm &= (lz >= p_lo[2]) & (lz <= p_hi[2])
    ax = np.abs(lx)
    finger = (ax >= f_lo[0]) & (ax <= f_hi[0]) & (np.abs(ly) <= f_hi[1])
    finger &= (lz >= f_lo[2]) & (lz <= f_hi[2])
    out = (palm | finger).any(axis=0)
    if mesh is not None and G:
        centres = np.stack(
            [
                (p_lo + p_hi) / 2,
                (f_lo + f_hi) / 2,
                (f_lo + f_hi) / 2 * np.array([-1.0, 1.0, 1.0]),
            ]
        )
        world = np.einsum("gij,cj->gci", R, centres) + t[:, None, :]
        inside = mesh.contains(world.reshape(-1, 3)).reshape(G, -1)
        out |= inside.any(axis=1)
    return out


def antipodal_grasps(
    mesh: trimesh.Trimesh,
    n_grasps: int = 200,
    rng: np.random.Generator | int | None = None,
    *,
    n_candidates: int = 2000,
    approaches_per_pair: int = 4,
    friction_deg: float = 15.0,
    max_width: float = MAX_OPENING - 0.004,
    n_surface: int = 2000,
) -> np.ndarray:
    """Up to ``n_grasps`` collision-free antipodal grasps ``(G, 4, 4)`` float64 (G may be
    smaller when the object offers few). Deterministic for a given ``rng`` (default seed 0).
    Raises ``ValueError`` for a mesh that is not watertight."""
    if not mesh.is_watertight:
        raise ValueError("antipodal_grasps: the mesh must be watertight")
    gen = as_generator(rng)
    pts, face = trimesh.sample.sample_surface(mesh, n_candidates, seed=gen)
    normals = mesh.face_normals[face]
    origins = pts - 1e-5 * normals
    locs, ray_idx, tri = mesh.ray.intersects_location(origins, -normals, multiple_hits=False)
    if len(ray_idx) == 0:
        return np.zeros((0, 4, 4))
    p, n = pts[ray_idx], normals[ray_idx]
    q, nq = np.asarray(locs), mesh.face_normals[tri]
    width = np.linalg.norm(q - p, axis=-1)
    ok = (width > 1e-3) & (width < max_width)
    ok &= np.einsum("ij,ij->i", nq, n) < -np.cos(np.radians(friction_deg))
    p, q, width = p[ok], q[ok], width[ok]
    if len(p) == 0:
        return np.zeros((0, 4, 4))
    x = (q - p) / width[:, None]
    centre = 0.5 * (p + q)
    k = approaches_per_pair
    x, centre = np.repeat(x, k, axis=0), np.repeat(centre, k, axis=0)
    # a random approach z perpendicular to x
    helper = np.where(
        np.abs(x[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]])
    )
    u = np.cross(x, helper)
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    v = np.cross(x, u)
    ang = gen.uniform(0.0, 2.0 * np.pi, size=len(x))[:, None]
    z = np.cos(ang) * u + np.sin(ang) * v
    y = np.cross(z, x)
    T = np.zeros((len(x), 4, 4))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2] = x, y, z
    T[:, :3, 3] = centre - GRASP_DEPTH * z
    T[:, 3, 3] = 1.0
    surface, _ = trimesh.sample.sample_surface(mesh, n_surface, seed=gen)
    surface = np.concatenate([surface, mesh.vertices])
    keep: list[np.ndarray] = []
    count = 0
    for start in range(0, len(T), 256):  # chunks bound the (G, M, 3) temporary
        chunk = T[start : start + 256]
        good = chunk[~gripper_collides(chunk, surface, mesh)]
        keep.append(good)
        count += len(good)
        if count >= 2 * n_grasps:
            break
    good = np.concatenate(keep) if keep else np.zeros((0, 4, 4))
    if len(good) > n_grasps:
        good = good[np.sort(gen.choice(len(good), size=n_grasps, replace=False))]
    return np.ascontiguousarray(good)


def synthetic_record(
    obj: ProceduralObject | str, seed: int = 0, n_grasps: int = 200
) -> GraspRecord:
    """A :class:`GraspRecord` of a procedural object (or of ``make_object(obj, seed)`` when
    ``obj`` is a category) with :func:`antipodal_grasps` as its grasps."""
    if isinstance(obj, str):
        obj = make_object(obj, seed)
    grasps = antipodal_grasps(obj.mesh, n_grasps, rng=obj.seed if obj.seed >= 0 else seed)
    return GraspRecord(
        name=obj.name,
        category=obj.category,
        mesh=obj.mesh,
        grasps=grasps,
        source="synthetic",
        meta={"params": dict(obj.params)},
    )


def synthetic_records(
    categories: Iterable[str] = CATEGORIES, seeds: Iterable[int] = (0, 1), n_grasps: int = 200
) -> list[GraspRecord]:
    """:func:`synthetic_record` for every category and seed (category-major order)."""
    seeds = list(seeds)
    return [synthetic_record(c, s, n_grasps) for c in categories for s in seeds]
