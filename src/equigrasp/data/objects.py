"""Procedural benchmark objects of the four categories: laptop, mug, bowl, pencil.

Each object is a union of **convex parts** (what a physics engine such as MuJoCo needs: one
convex mesh geom per part) together with the **watertight triangle mesh of their union**
(what surface sampling and ray casting need), computed with manifold3d booleans.

Object frame (all categories), in metres:

- the object rests on the plane ``z = 0`` in its natural upright pose (lowest point at
  ``z = 0``, gravity along ``-z``);
- ``mug`` / ``bowl``: the body's axis of revolution is the ``z`` axis (``x = y = 0``); the mug
  handle points to ``+x`` and lies in the ``x-z`` plane;
- ``laptop``: the base is centred on ``x = y = 0`` with its depth along ``x`` and its width
  (the hinge direction) along ``y``; the hinge is at the back edge (``x = -depth/2``) and the
  opened lid rises from there (leaning towards ``-x`` for angles above 90 degrees);
- ``pencil``: lies on one flat face of its hexagon, axis along ``x``, centred so that it spans
  ``x in [-length/2, length/2]``; the sharpened tip points to ``+x``.

Sizes are those of common objects of each category (see :data:`PARAM_RANGES`), one narrow
shape per category; generator v2 (:mod:`equigrasp.data.objects_v2`, ``make_object(...,
generator=2)``) spans the range of shapes real objects take. Everything is deterministic:
the same seed gives the same parameters and the same vertices byte for byte, and
``make_object(category, params=obj.params)`` rebuilds an identical object.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import manifold3d
import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from equigrasp.data.names import CATEGORIES

__all__ = [
    "CATEGORIES",
    "INT_PARAMS",
    "PARAM_RANGES",
    "ProceduralObject",
    "make_object",
    "make_objects",
    "sample_params",
]


#: Uniform sampling range ``(low, high)`` of every continuous parameter, per category
#: (metres, degrees for ``lid_angle_deg``, dimensionless ratios otherwise).
PARAM_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "mug": {
        "radius": (0.035, 0.05),  # outer radius of the body at the rim (its largest radius)
        "height": (0.08, 0.12),
        "wall": (0.003, 0.005),
        "bottom": (0.004, 0.008),
        "taper": (0.0, 0.12),  # bottom radius = radius * (1 - taper)
        "handle_low": (0.12, 0.30),  # handle attachment heights, fractions of the height
        "handle_high": (0.70, 0.88),
        "handle_reach": (0.018, 0.035),  # how far the handle stands out of the wall
        "handle_exponent": (2.0, 5.0),  # superellipse exponent: 2 = round "C", 5 = boxy "D"
        "handle_width": (0.008, 0.016),  # along y
        "handle_thickness": (0.005, 0.009),  # in the x-z plane
    },
    "bowl": {
        "radius": (0.06, 0.10),  # outer rim radius
        "height": (0.04, 0.08),
        "wall": (0.004, 0.006),  # normal wall thickness
        "foot_ratio": (0.35, 0.60),  # flat bottom radius / rim radius
        "profile_exponent": (1.3, 2.5),  # 1 = conical, larger = rounder (flatter bottom)
    },
    "laptop": {
        "width": (0.25, 0.38),  # along y (hinge direction)
        "depth": (0.18, 0.26),  # along x
        "thickness": (0.008, 0.020),  # base thickness
        "lid_ratio": (0.35, 0.60),  # lid thickness / base thickness
        "lid_depth_ratio": (0.90, 1.00),  # lid depth / base depth
        "lid_angle_deg": (90.0, 130.0),  # opening angle (90 = upright)
    },
    "pencil": {
        "length": (0.14, 0.19),  # total length
        "width": (0.006, 0.008),  # hexagon across flats
        "tip_length": (0.012, 0.025),  # sharpened cone
        "tip_radius": (0.0003, 0.0008),  # radius of the blunt graphite point
        "eraser_length": (0.008, 0.014),  # ignored when has_eraser == 0
    },
}

#: Integer parameters: resolution of the polygonal approximation and discrete options.
INT_PARAMS: dict[str, dict[str, int]] = {
    "mug": {"segments": 24, "handle_segments": 10},
    "bowl": {"segments": 20, "profile_segments": 6},
    "laptop": {},
    "pencil": {"has_eraser": 1},
}

_SEED_SALT = {"laptop": 101, "mug": 202, "bowl": 303, "pencil": 404}


@dataclass
class ProceduralObject:
    """A procedural benchmark object.

    Attributes:
        category: one of :data:`CATEGORIES`.
        seed: the seed its parameters were sampled from (``-1`` when built from explicit
            parameters).
        params: JSON-serialisable ``{name: float | int}``; ``make_object(category,
            params=params)`` rebuilds the object exactly.
        parts: convex parts, each a ``(V_i, 3)`` float64 array of the part's vertices (every
            one a vertex of its convex hull), metres, object frame.
        mesh: the watertight union of the parts (``trimesh.Trimesh``, metres, object frame).
    """

    category: str
    seed: int
    params: dict[str, Any]
    parts: list[np.ndarray]
    mesh: trimesh.Trimesh = field(repr=False)

    @property
    def name(self) -> str:
        """``"<category>_<seed:06d>"``, or ``"<category>_p<hash>"`` for explicit parameters."""
        if self.seed >= 0:
            return f"{self.category}_{self.seed:06d}"
        digest = hashlib.sha1(json.dumps(self.params, sort_keys=True).encode()).hexdigest()
        return f"{self.category}_p{digest[:8]}"

    def to_dict(self) -> dict[str, Any]:
        """``{"category", "seed", "params"}``: everything needed to rebuild the object."""
        return {"category": self.category, "seed": self.seed, "params": dict(self.params)}


def _check_category(category: str) -> str:
    if category not in CATEGORIES:
        raise ValueError(f"unknown object category {category!r}; expected one of {CATEGORIES}")
    return category


def sample_params(category: str, seed: int) -> dict[str, Any]:
    """Seeded random parameters of one object (uniform in :data:`PARAM_RANGES`).

    Returns a JSON-serialisable dict of Python floats and ints.
    """
    _check_category(category)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng([_SEED_SALT[category], int(seed)])
    params: dict[str, Any] = {}
    for key, (lo, hi) in PARAM_RANGES[category].items():
        params[key] = float(rng.uniform(lo, hi))
    params.update(INT_PARAMS[category])
    if category == "pencil":
        params["has_eraser"] = int(rng.uniform() < 0.6)
    return params


# ----------------------------------------------------------------------------- geometry


def _ring(radius: float, n: int, z: float, phase: float = 0.0) -> np.ndarray:
    """``n`` points of a regular polygon of circumradius ``radius`` at height ``z``: ``(n, 3)``."""
    a = phase + 2.0 * np.pi * np.arange(n) / n
    return np.stack([radius * np.cos(a), radius * np.sin(a), np.full(n, z)], axis=-1)


def _revolved_pieces(
    profile_outer: np.ndarray, profile_inner: np.ndarray, n: int, lap: float
) -> list[np.ndarray]:
    """Convex pieces of a thin shell of revolution about ``z``.

    ``profile_outer``/``profile_inner``: ``(m + 1, 2)`` knots ``(r, z)``; the solid bounded by
    the outer profile must be convex (``r(z)`` concave). Piece ``(i, j)`` is the hull of the
    profile quad ``j..j+1`` swept over polygon edge ``i``, plus a few points on the *outer*
    faces of its neighbours, ``lap`` metres past the shared edges. Because the outer solid is
    convex and every added point is on the material side of the piece's inner face, each hull
    stays inside the polygonal shell while overlapping its neighbours (faces that are merely
    shared are numerically fragile in the boolean union).
    """
    ang = 2.0 * np.pi * np.arange(n) / n
    cs = np.stack([np.cos(ang), np.sin(ang)], axis=-1)  # (n, 2)
    m = len(profile_outer) - 1

    def at(rz: np.ndarray, i: int) -> np.ndarray:
        c, s = cs[i % n]
        return np.array([rz[0] * c, rz[0] * s, rz[1]])

    def toward(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        d = b - a
        return a + d * min(0.25, lap / float(np.linalg.norm(d)))

    pieces = []
    for i in range(n):
        for j in range(m):
            knots = (profile_outer[j], profile_outer[j + 1], profile_inner[j], profile_inner[j + 1])
            pts = [at(rz, i) for rz in knots] + [at(rz, i + 1) for rz in knots]
            for rz in (profile_outer[j], profile_outer[j + 1]):  # angular overlap
                pts.append(toward(at(rz, i + 1), at(rz, i + 2)))
                pts.append(toward(at(rz, i), at(rz, i - 1)))
            for k in (i, i + 1):  # overlap along the profile
                if j + 1 < m:
                    pts.append(toward(at(profile_outer[j + 1], k), at(profile_outer[j + 2], k)))
                if j > 0:
                    pts.append(toward(at(profile_outer[j], k), at(profile_outer[j - 1], k)))
            pieces.append(np.asarray(pts, dtype=np.float64))
    return pieces


def _box(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The 8 corners of an axis-aligned box, ``(8, 3)``."""
    return np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])],
        dtype=np.float64,
    )


def _mug_parts(p: dict[str, Any]) -> list[np.ndarray]:
    R, H, w, tb = p["radius"], p["height"], p["wall"], p["bottom"]
    n, nh = p["segments"], p["handle_segments"]
    Rb = R * (1.0 - p["taper"])
    parts: list[np.ndarray] = []
    # bottom: a full-radius slab that overlaps the lowest part of the wall
    rb_top = Rb + (R - Rb) * tb / H
    parts.append(np.concatenate([_ring(Rb, n, 0.0), _ring(rb_top, n, tb)]))
    # wall: one convex piece per polygon edge, the full height
    outer = np.array([[Rb, 0.0], [R, H]])
    inner = np.array([[Rb - w, 0.0], [R - w, H]])
    parts.extend(_revolved_pieces(outer, inner, n, lap=0.5 * w))

    # handle: a superellipse arc in the x-z plane, swept with an elliptic cross-section
    z_lo, z_hi = p["handle_low"] * H, p["handle_high"] * H
    zc, b = 0.5 * (z_lo + z_hi), 0.5 * (z_hi - z_lo)
    inset = 0.4 * w  # the handle ends sit inside the wall

    def wall_x(z: np.ndarray) -> np.ndarray:
        return Rb + (R - Rb) * z / H - inset

    a = p["handle_reach"] + inset
    e = p["handle_exponent"]

    def path(u: np.ndarray) -> np.ndarray:
        t = -0.5 * np.pi + np.pi * u
        sn, cs = np.sin(t), np.clip(np.cos(t), 0.0, None)
        z = zc + b * np.sign(sn) * np.abs(sn) ** (2.0 / e)
        x = wall_x(z) + a * cs ** (2.0 / e)
        return np.stack([x, np.zeros_like(x), z], axis=-1)

    u = np.linspace(0.0, 1.0, nh + 1)
    knots = path(u)
    h = 1e-4
    tangents = path(np.clip(u + h, 0, 1)) - path(np.clip(u - h, 0, 1))
    tangents /= np.linalg.norm(tangents, axis=-1, keepdims=True)
    y_axis = np.array([0.0, 1.0, 0.0])
    phi = 2.0 * np.pi * (np.arange(8) + 0.5) / 8
    hw, ht = 0.5 * p["handle_width"], 0.5 * p["handle_thickness"]
    sections = []
    for P, T in zip(knots, tangents, strict=True):
        N = np.cross(y_axis, T)
        N /= np.linalg.norm(N)
        sections.append(P + hw * np.cos(phi)[:, None] * y_axis + ht * np.sin(phi)[:, None] * N)
    # consecutive pieces overlap by ``2 * lap`` along the path (shared faces alone are
    # numerically fragile for the boolean union)
    lap = 0.25 * ht
    for k in range(nh):
        start = sections[k] - (lap * tangents[k] if k > 0 else 0.0)
        end = sections[k + 1] + (lap * tangents[k + 1] if k + 1 < nh else 0.0)
        parts.append(np.concatenate([start, end]))
    return parts


def _bowl_profile(p: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Outer and inner profile knots ``(m + 1, 2)`` of ``(r, z)`` of the bowl wall."""
    R, H, w = p["radius"], p["height"], p["wall"]
    rb, k, m = p["foot_ratio"] * R, p["profile_exponent"], p["profile_segments"]

    def curve(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return rb + (R - rb) * (1.0 - (1.0 - u) ** k), H * u

    def deriv(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return (R - rb) * k * (1.0 - u) ** (k - 1.0), np.full_like(u, H)

    dense = np.linspace(0.0, 1.0, 2001)
    r_d, z_d = curve(dense)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(r_d), np.diff(z_d)))])
    u = np.interp(np.linspace(0.0, arc[-1], m + 1), arc, dense)
    u[0], u[-1] = 0.0, 1.0
    r, z = curve(u)
    dr, dz = deriv(u)
    norm = np.hypot(dr, dz)
    nr, nz = dz / norm, -dr / norm  # outward normal of the outer surface in the (r, z) plane
    outer = np.stack([r, z], axis=-1)
    inner = np.stack([r - w * nr, z - w * nz], axis=-1)
    return outer, inner


def _bowl_parts(p: dict[str, Any]) -> list[np.ndarray]:
    n = p["segments"]
    outer, inner = _bowl_profile(p)
    lap = 0.2 * p["wall"]
    # flat bottom: a frustum slab below the lowest wall ring, reaching ``lap`` up its outer face
    d = outer[1] - outer[0]
    o_up = outer[0] + d * min(0.25, lap / float(np.linalg.norm(d)))
    parts = [
        np.concatenate(
            [
                _ring(outer[0, 0], n, 0.0),
                _ring(inner[0, 0], n, inner[0, 1]),
                _ring(o_up[0], n, o_up[1]),
            ]
        )
    ]
    parts.extend(_revolved_pieces(outer, inner, n, lap=lap))
    return parts


def _laptop_parts(p: dict[str, Any]) -> list[np.ndarray]:
    W, D, tb = p["width"], p["depth"], p["thickness"]
    tl = p["lid_ratio"] * tb
    Dl = p["lid_depth_ratio"] * D
    th = math.radians(p["lid_angle_deg"])
    base = _box(np.array([-D / 2, -W / 2, 0.0]), np.array([D / 2, W / 2, tb]))
    # lid: box (u along the lid, v across its thickness) rotated about the hinge axis (along y
    # through (-D/2 + tl/2, tb)); its hinge end (u in [-tl/2, 0]) is buried in the base
    hinge = np.array([-D / 2 + tl / 2, 0.0, tb])
    d_u = np.array([math.cos(th), 0.0, math.sin(th)])
    d_v = np.array([-math.sin(th), 0.0, math.cos(th)])
    lid = np.array(
        [
            hinge + uu * d_u + vv * d_v + np.array([0.0, yy, 0.0])
            for uu in (-tl / 2, Dl)
            for vv in (-tl / 2, tl / 2)
            for yy in (-W / 2, W / 2)
        ]
    )
    return [base, lid]


def _pencil_parts(p: dict[str, Any]) -> list[np.ndarray]:
    L, s = p["length"], p["width"]
    rc = s / math.sqrt(3.0)  # circumradius of the hexagon (across flats = s)
    zc = s / 2.0  # resting on a flat face
    x0, x1 = -L / 2, L / 2
    x_tip = x1 - p["tip_length"]
    x_body0 = x0 + (p["eraser_length"] if p["has_eraser"] else 0.0)

    def hexagon(x: float, r: float, n: int = 6, phase: float = 0.0) -> np.ndarray:
        a = phase + 2.0 * np.pi * np.arange(n) / n
        return np.stack([np.full(n, x), r * np.cos(a), zc + r * np.sin(a)], axis=-1)

    parts = [
        np.concatenate([hexagon(x_body0, rc), hexagon(x_tip, rc)]),  # wooden hexagonal body
        np.concatenate(  # sharpened tip, reaching 1 mm back into the body
            [hexagon(x_tip - 0.001, rc), hexagon(x_tip, rc), hexagon(x1, p["tip_radius"])]
        ),
    ]
    if p["has_eraser"]:
        r_e = 0.46 * s  # ferrule + eraser: a 12-gon slightly inside the hexagon's flats
        overlap = min(0.002, 0.5 * (x_tip - x_body0))
        parts.append(
            np.concatenate(
                [hexagon(x0, r_e, 12, np.pi / 12), hexagon(x_body0 + overlap, r_e, 12, np.pi / 12)]
            )
        )
    return parts


_BUILDERS: dict[str, Callable[[dict[str, Any]], list[np.ndarray]]] = {
    "mug": _mug_parts,
    "bowl": _bowl_parts,
    "laptop": _laptop_parts,
    "pencil": _pencil_parts,
}


def _validate_params(category: str, params: dict[str, Any]) -> dict[str, Any]:
    if not isinstance(params, dict):
        raise ValueError(f"{category} params must be a dict, got {type(params).__name__}")
    expected = set(PARAM_RANGES[category]) | set(INT_PARAMS[category])
    missing, unknown = expected - set(params), set(params) - expected
    if missing or unknown:
        raise ValueError(
            f"bad {category} params: missing {sorted(missing)}, unknown {sorted(unknown)}"
        )
    out: dict[str, Any] = {}
    for key in PARAM_RANGES[category]:
        val = params[key]
        if isinstance(val, bool) or not isinstance(val, (int, float, np.integer, np.floating)):
            raise ValueError(f"{category} param {key!r} must be a number, got {val!r}")
        val = float(val)
        if not math.isfinite(val) or (val <= 0.0 and key != "taper"):
            raise ValueError(f"{category} param {key!r} must be finite and positive, got {val}")
        out[key] = val
    for key in INT_PARAMS[category]:
        val = params[key]
        if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 0:
            raise ValueError(f"{category} param {key!r} must be a non-negative int, got {val!r}")
        out[key] = int(val)
    # geometric consistency (values outside PARAM_RANGES are allowed if they make sense)
    if category == "mug":
        if not (0.0 <= out["taper"] < 0.5):
            raise ValueError(f"mug taper must be in [0, 0.5), got {out['taper']}")
        if (
            out["wall"] >= 0.5 * out["radius"] * (1 - out["taper"])
            or out["bottom"] >= out["height"] / 2
        ):
            raise ValueError("mug wall/bottom too thick for its radius/height")
        if not (0.0 < out["handle_low"] < out["handle_high"] < 1.0):
            raise ValueError("mug handle heights must satisfy 0 < handle_low < handle_high < 1")
        if out["segments"] < 8 or out["handle_segments"] < 2:
            raise ValueError("mug needs segments >= 8 and handle_segments >= 2")
    elif category == "bowl":
        if out["foot_ratio"] >= 1.0 or out["wall"] >= 0.3 * out["foot_ratio"] * out["radius"]:
            raise ValueError("bowl foot_ratio must be < 1 and the wall thin against the foot")
        if out["profile_exponent"] < 1.0 or out["wall"] >= 0.5 * out["height"]:
            raise ValueError("bowl profile_exponent must be >= 1 and the wall < height / 2")
        if out["segments"] < 8 or out["profile_segments"] < 1:
            raise ValueError("bowl needs segments >= 8 and profile_segments >= 1")
    elif category == "laptop":
        if not (0.0 <= out["lid_angle_deg"] <= 180.0) or out["lid_ratio"] > 0.7:
            raise ValueError("laptop lid_angle_deg must be in [0, 180] and lid_ratio <= 0.7")
    elif category == "pencil":
        budget = out["length"] - out["tip_length"] - out["eraser_length"] * out["has_eraser"]
        if budget <= 0.01 or out["tip_radius"] >= out["width"] / 2:
            raise ValueError("pencil tip/eraser too long for its length, or tip too wide")
        if out["has_eraser"] not in (0, 1):
            raise ValueError("pencil has_eraser must be 0 or 1")
    return out


def _hull_vertices(points: np.ndarray) -> np.ndarray:
    """The extreme points of ``points`` ``(V, 3)``, in their original order: ``(V', 3)``."""
    pts = np.asarray(points, dtype=np.float64)
    idx = np.sort(ConvexHull(pts).vertices)
    return np.ascontiguousarray(pts[idx])


def _union_mesh(parts: list[np.ndarray], what: str) -> trimesh.Trimesh:
    """Watertight union of the convex hulls of ``parts`` (manifold3d)."""
    hulls = [manifold3d.Manifold.hull_points(np.ascontiguousarray(pts)) for pts in parts]
    union = manifold3d.Manifold.batch_boolean(hulls, manifold3d.OpType.Add)
    out = union.to_mesh64()
    verts = np.asarray(out.vert_properties, dtype=np.float64)[:, :3]
    faces = np.asarray(out.tri_verts, dtype=np.int64)
    mesh = trimesh.Trimesh(verts, faces, process=False)
    if not mesh.is_watertight or mesh.body_count != 1:
        raise ValueError(
            f"{what}: the union of its parts is not a single watertight body "
            f"(watertight={mesh.is_watertight}, bodies={mesh.body_count})"
        )
    return mesh


def make_object(
    category: str,
    seed: int | None = None,
    params: dict[str, Any] | None = None,
    generator: int = 1,
) -> ProceduralObject:
    """Build a procedural object from a seed (parameters via :func:`sample_params`, or
    :func:`equigrasp.data.objects_v2.sample_params_v2` with ``generator=2``) or from
    explicit ``params`` (which take precedence; ``seed`` is then only recorded; parameters
    with ``"generator": 2`` are generator v2's, whatever ``generator`` says).

    With neither, ``seed = 0``. Raises ``ValueError`` for an unknown category, an unknown
    generator or bad params.
    """
    from equigrasp.data import objects_v2

    _check_category(category)
    if generator not in (1, objects_v2.GENERATOR_VERSION):
        raise ValueError(f"unknown object generator {generator!r}; expected 1 or 2")
    if params is None:
        seed = 0 if seed is None else seed
        if generator == objects_v2.GENERATOR_VERSION:
            sample_params(category, seed)  # the same seed checks as generator v1
            params = objects_v2.sample_params_v2(category, int(seed))
        else:
            params = sample_params(category, seed)
    else:
        if not isinstance(params, dict):
            raise ValueError(f"{category} params must be a dict, got {type(params).__name__}")
        seed = -1 if seed is None else int(seed)
    if params.get("generator", 1) == objects_v2.GENERATOR_VERSION:
        params = objects_v2.validate_params_v2(category, params)
        raw_parts = objects_v2.build_parts_v2(category, params)
    else:
        params = _validate_params(category, params)
        raw_parts = _BUILDERS[category](params)
    parts = [_hull_vertices(pt) for pt in raw_parts]
    what = f"{category} object (seed {seed})"
    mesh = _union_mesh(parts, what)
    return ProceduralObject(
        category=category, seed=int(seed), params=params, parts=parts, mesh=mesh
    )


def make_objects(
    category: str, seeds: list[int] | range, generator: int = 1
) -> list[ProceduralObject]:
    """``[make_object(category, seed, generator=generator) for seed in seeds]``."""
    return [make_object(category, int(s), generator=generator) for s in seeds]
