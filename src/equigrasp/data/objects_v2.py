"""Generator v2: procedural objects spanning the shapes real objects of each category take.

Generator v1 (:mod:`equigrasp.data.objects`) makes one narrow shape per category: straight
mugs with one handle, laptops opened to about the same angle, pencils 6-8 mm wide. Real
objects vary far more inside a category, and a model trained on v1 learns v1's shapes rather
than grasping geometry. Generator v2 samples, per category:

- ``mug`` (mugs and cups): body 50-110 mm across (some wider than the gripper's 80 mm
  opening, so that only the handle can be grasped), 60-140 mm tall; straight, tapered,
  barrel and flared profiles; walls 2-12 mm; flat or rounded (beaded) rims; hollow or solid
  bodies (collision meshes of real mugs are often solid); no handle, an open handle (a
  superellipse arc from round "C" through "D" to square) or a closed ring, with
  cross-sections from a 3 mm wire to a 14 mm bar, at several heights and reaches;
- ``bowl``: 90-280 mm across, shallow (plate-like) to deep; conical, rounded and elliptic
  (hemispherical) profiles; flat bottoms of several sizes; optional foot ring and beaded rim;
  walls 2-12 mm;
- ``pencil`` (pencils, pens, markers): hexagonal or round, 5-22 mm across, 80-200 mm long;
  sharpened, pen-tip or flat front ends; flat, eraser or cap back ends; a clip on some caps;
- ``laptop``: 240-420 mm wide, lid from closed (0 deg) to flat open (180 deg), base 10-35 mm
  (optionally wedge-shaped, thinner at the front), lid 4-12 mm.

Every continuous parameter is drawn uniformly from its range in :data:`PARAM_RANGES_V2`
(some ranges shrink with the object's other parameters; the stored value is always the
one used), every discrete option from :data:`CHOICES_V2`. The frame is generator v1's (see
:mod:`equigrasp.data.objects`): resting on ``z = 0``, mug/bowl axis along ``z`` with the
handle towards ``+x``, laptop hinge along ``y`` at the back (``-x``), pencil axis along
``x`` with its front end towards ``+x``. Objects are unions of convex parts with the
watertight mesh of their union, deterministic from the seed byte for byte; the parameters
carry ``"generator": 2`` so that ``make_object(category, params=obj.params)`` rebuilds them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from equigrasp.data.objects import _revolved_pieces, _ring

__all__ = [
    "CHOICES_V2",
    "GENERATOR_VERSION",
    "PARAM_RANGES_V2",
    "build_parts_v2",
    "matching_seeds_v2",
    "parse_only",
    "sample_params_v2",
    "validate_params_v2",
]

#: The value of ``params["generator"]`` that marks a generator-v2 object.
GENERATOR_VERSION = 2

#: Nominal sampling range ``(low, high)`` of every continuous parameter (metres, degrees
#: for angles, ratios otherwise). A few upper bounds shrink with other parameters of the
#: same object (e.g. the wall cannot exceed a third of the radius); see ``_sample_*``.
PARAM_RANGES_V2: dict[str, dict[str, tuple[float, float]]] = {
    "mug": {
        "radius": (0.025, 0.055),  # largest outer radius of the body
        "height": (0.06, 0.14),
        "wall": (0.002, 0.012),
        "bottom": (0.003, 0.012),  # bottom thickness (hollow bodies)
        "taper": (0.05, 0.30),  # tapered/flared: smallest radius = radius * (1 - taper)
        "flare_exponent": (1.5, 3.0),  # flared: r(u) = rb + (R - rb) * u ** e
        "bulge": (0.05, 0.20),  # barrel: end radius = radius * (1 - bulge)
        "rim_bead": (0.001, 0.004),  # rounded rim: bead radius beyond half the wall
        "handle_low": (0.08, 0.40),  # attachment heights, fractions of the height
        "handle_high": (0.60, 0.95),
        "handle_reach": (0.012, 0.045),  # how far an open handle stands out of the wall
        "handle_exponent": (2.0, 8.0),  # 2 = round "C", ~4 = "D", 8 = square
        "ring_radius": (0.007, 0.020),  # ring handle: radius of the hole
        "handle_width": (0.003, 0.022),  # cross-section along y
        "handle_thickness": (0.003, 0.014),  # cross-section in the x-z plane
    },
    "bowl": {
        "radius": (0.045, 0.14),  # outer rim radius
        "depth_ratio": (0.15, 0.90),  # height / radius: plate-like to deep
        "foot_ratio": (0.20, 0.65),  # flat bottom radius / rim radius
        "profile_exponent": (1.0, 3.0),  # power profile: 1 = conical, larger = rounder
        "wall": (0.002, 0.012),
        "foot_height": (0.003, 0.012),  # foot ring
        "foot_width": (0.003, 0.008),
        "foot_position": (0.60, 1.00),  # foot ring outer radius / flat bottom radius
        "rim_bead": (0.001, 0.004),
    },
    "pencil": {
        "width": (0.005, 0.022),  # across flats (hexagonal) or diameter (round)
        "length": (0.08, 0.20),
        "tip_length": (0.008, 0.030),  # sharpened or pen-tip cone
        "tip_radius": (0.0003, 0.0015),
        "eraser_length": (0.006, 0.015),
        "cap_length": (0.020, 0.060),
        "cap_extra": (0.0005, 0.002),  # cap radius - body radius
        "clip_length": (0.020, 0.050),
        "clip_width": (0.002, 0.005),
        "clip_thickness": (0.0008, 0.002),
        "clip_gap": (0.0005, 0.002),  # between the cap surface and the clip
    },
    "laptop": {
        "width": (0.24, 0.42),  # along y (hinge direction)
        "aspect": (0.60, 0.78),  # depth / width
        "thickness": (0.010, 0.035),  # base thickness at the back
        "front_ratio": (0.55, 1.00),  # base thickness at the front / at the back
        "lid_thickness": (0.004, 0.012),
        "lid_depth_ratio": (0.90, 1.00),
        "lid_angle_deg": (0.0, 180.0),  # 0 = closed, 90 = upright, 180 = flat open
    },
}

#: Discrete options ``{name: (values, probabilities)}``.
CHOICES_V2: dict[str, dict[str, tuple[tuple[int, ...], tuple[float, ...]]]] = {
    "mug": {
        "profile": ((0, 1, 2, 3), (0.3, 0.3, 0.2, 0.2)),  # straight, tapered, barrel, flared
        "solid": ((0, 1), (0.7, 0.3)),
        "rim": ((0, 1), (0.5, 0.5)),  # flat, rounded
        "handle": ((0, 1, 2), (0.15, 0.7, 0.15)),  # none, open (superellipse), ring
    },
    "bowl": {
        "profile": ((0, 1), (0.6, 0.4)),  # power, elliptic
        "foot": ((0, 1), (0.5, 0.5)),
        "rim": ((0, 1), (0.6, 0.4)),
    },
    "pencil": {
        "section": ((0, 1), (0.5, 0.5)),  # hexagonal, round
        "front": ((0, 1, 2), (0.45, 0.3, 0.25)),  # sharpened, pen tip, flat
        "back": ((0, 1, 2), (0.3, 0.3, 0.4)),  # flat, eraser, cap
        "clip": ((0, 1), (0.5, 0.5)),  # on a cap only
    },
    "laptop": {},
}

#: Polygon resolutions (fixed; part of the parameters so that old objects rebuild exactly).
RESOLUTION_V2: dict[str, dict[str, int]] = {
    "mug": {"segments": 24, "profile_segments": 4, "handle_segments": 12},
    "bowl": {"segments": 24, "profile_segments": 6},
    "pencil": {"round_segments": 16},
    "laptop": {},
}

_SEED_SALT_V2 = {"laptop": 1101, "mug": 1202, "bowl": 1303, "pencil": 1404}


# ----------------------------------------------------------------------------- sampling


class _Draw:
    """Draws parameters in a fixed order from one seeded generator."""

    def __init__(self, category: str, seed: int) -> None:
        self.rng = np.random.default_rng([_SEED_SALT_V2[category], GENERATOR_VERSION, seed])
        self.ranges = PARAM_RANGES_V2[category]
        self.choices = CHOICES_V2[category]
        self.out: dict[str, Any] = {"generator": GENERATOR_VERSION}

    def uniform(self, key: str, hi: float | None = None, lo: float | None = None) -> float:
        rlo, rhi = self.ranges[key]
        lo_ = rlo if lo is None else max(rlo, lo)
        hi_ = rhi if hi is None else min(rhi, hi)
        hi_ = max(hi_, lo_)
        val = float(self.rng.uniform(lo_, hi_))
        self.out[key] = val
        return val

    def choice(self, key: str) -> int:
        values, probs = self.choices[key]
        val = int(values[int(self.rng.choice(len(values), p=np.asarray(probs)))])
        self.out[key] = val
        return val


def _sample_mug(d: _Draw) -> None:
    R = d.uniform("radius")
    H = d.uniform("height")
    profile = d.choice("profile")
    taper = d.uniform("taper")
    d.uniform("flare_exponent")
    bulge = d.uniform("bulge")
    r_min = R * (1.0 - (taper if profile in (1, 3) else bulge if profile == 2 else 0.0))
    d.choice("solid")
    d.uniform("wall", hi=r_min / 3.0)
    d.uniform("bottom", hi=0.15 * H)
    d.choice("rim")
    d.uniform("rim_bead")
    d.choice("handle")
    d.uniform("handle_low")
    d.uniform("handle_high")
    d.uniform("handle_reach")
    d.uniform("handle_exponent")
    t = d.uniform("handle_thickness")
    d.uniform("handle_width", lo=0.5 * t, hi=3.0 * t)
    d.uniform("ring_radius")


def _sample_bowl(d: _Draw) -> None:
    R = d.uniform("radius")
    ratio = d.uniform("depth_ratio")
    foot = d.uniform("foot_ratio")
    d.choice("profile")
    d.uniform("profile_exponent")
    d.uniform("wall", hi=min(0.3 * foot * R, 0.35 * ratio * R))
    d.choice("foot")
    d.uniform("foot_height")
    d.uniform("foot_width", hi=0.3 * foot * R)
    d.uniform("foot_position")
    d.choice("rim")
    d.uniform("rim_bead")


def _sample_pencil(d: _Draw) -> None:
    d.choice("section")
    w = d.uniform("width")
    L = d.uniform("length")
    d.choice("front")
    d.uniform("tip_length", hi=max(0.12 * L, 1.2 * w))
    d.uniform("tip_radius", hi=0.2 * w)
    d.choice("back")
    d.uniform("eraser_length")
    d.uniform("cap_length", hi=0.35 * L)
    d.uniform("cap_extra")
    d.choice("clip")
    d.uniform("clip_length", hi=0.9 * d.out["cap_length"])
    d.uniform("clip_width", hi=0.8 * w)
    d.uniform("clip_thickness")
    d.uniform("clip_gap")


def _sample_laptop(d: _Draw) -> None:
    d.uniform("width")
    d.uniform("aspect")
    tb = d.uniform("thickness")
    d.uniform("front_ratio", lo=0.010 / tb)
    d.uniform("lid_thickness")
    d.uniform("lid_depth_ratio")
    d.uniform("lid_angle_deg")


_SAMPLERS: dict[str, Callable[[_Draw], None]] = {
    "mug": _sample_mug,
    "bowl": _sample_bowl,
    "pencil": _sample_pencil,
    "laptop": _sample_laptop,
}


def sample_params_v2(category: str, seed: int) -> dict[str, Any]:
    """Seeded generator-v2 parameters of one object: a JSON-serialisable dict of Python
    floats and ints with ``"generator": 2``."""
    d = _Draw(category, int(seed))
    _SAMPLERS[category](d)
    d.out.update(RESOLUTION_V2[category])
    return d.out


def parse_only(category: str, items: Sequence[str]) -> dict[str, int]:
    """``["handle=0", ...]`` to ``{"handle": 0}``: discrete generator-v2 options that every
    object must take (:func:`matching_seeds_v2`).

    Raises ``ValueError`` naming the first item that is not ``OPTION=VALUE`` with an option
    of :data:`CHOICES_V2` for ``category`` and one of its values.
    """
    options = CHOICES_V2.get(category)
    if options is None:
        raise ValueError(f"unknown category {category!r}")
    out: dict[str, int] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or key not in options:
            known = ", ".join(sorted(options)) or "none"
            raise ValueError(
                f"--only {item!r}: expected OPTION=VALUE with a {category} option of "
                f"generator 2 ({known})"
            )
        values = options[key][0]
        try:
            val = int(text)
        except ValueError:
            val = None
        if val not in values:
            raise ValueError(f"--only {item!r}: {category} {key} takes one of {values}")
        out[key] = val
    return out


def matching_seeds_v2(category: str, first: int, count: int, only: dict[str, int]) -> list[int]:
    """The first ``count`` seeds ``first, first + 1, ...`` whose generator-v2 parameters take
    every option value of ``only`` (e.g. ``{"handle": 0}``: cups without a handle).

    The objects are exactly those :func:`sample_params_v2` draws from these seeds, so they
    keep the generator's distribution of every other parameter (conditioned on ``only``)
    and rebuild from their seed. Looks at most 100000 seeds (one ``data generate --seed``
    block); raises ``ValueError`` if fewer match.
    """
    seeds: list[int] = []
    for s in range(first, first + 100000):
        if len(seeds) == count:
            break
        p = sample_params_v2(category, s)
        if all(p[k] == v for k, v in only.items()):
            seeds.append(s)
    if len(seeds) < count:
        raise ValueError(f"only {len(seeds)} of 100000 {category} seeds from {first} match {only}")
    return seeds


def validate_params_v2(category: str, params: dict[str, Any]) -> dict[str, Any]:
    """Check explicit generator-v2 parameters (keys, types, ranges); returns a clean copy.

    Raises ``ValueError`` naming the first bad parameter.
    """
    expected = (
        set(PARAM_RANGES_V2[category])
        | set(CHOICES_V2[category])
        | set(RESOLUTION_V2[category])
        | {"generator"}
    )
    missing, unknown = expected - set(params), set(params) - expected
    if missing or unknown:
        raise ValueError(
            f"bad {category} v2 params: missing {sorted(missing)}, unknown {sorted(unknown)}"
        )
    out: dict[str, Any] = {"generator": GENERATOR_VERSION}
    for key, (lo, hi) in PARAM_RANGES_V2[category].items():
        val = params[key]
        if isinstance(val, bool) or not isinstance(val, (int, float, np.integer, np.floating)):
            raise ValueError(f"{category} param {key!r} must be a number, got {val!r}")
        val = float(val)
        if not (math.isfinite(val) and lo - 1e-12 <= val <= hi + 1e-12):
            raise ValueError(f"{category} param {key!r} = {val} is outside [{lo}, {hi}]")
        out[key] = val
    for key, (values, _) in CHOICES_V2[category].items():
        val = params[key]
        if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val not in values:
            raise ValueError(f"{category} param {key!r} must be one of {values}, got {val!r}")
        out[key] = int(val)
    for key, default in RESOLUTION_V2[category].items():
        val = params[key]
        if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 1:
            raise ValueError(f"{category} param {key!r} must be a positive int, got {val!r}")
        if key == "segments" and val < 8:
            raise ValueError(f"{category} needs segments >= 8, got {val}")
        out[key] = int(val) if val else default
    if category == "mug" and not out["handle_low"] < out["handle_high"]:
        raise ValueError("mug handle_low must be below handle_high")
    return out


# ----------------------------------------------------------------------------- geometry


def _bead(r: float, z: float, radius: float, n: int, phase_pts: int = 8) -> list[np.ndarray]:
    """A ring of ``n`` convex pieces approximating a torus of tube ``radius`` about the
    circle of radius ``r`` at height ``z``: a rounded rim."""
    phi = 2.0 * np.pi * np.arange(phase_pts) / phase_pts
    sec = np.stack([r + radius * np.cos(phi), z + radius * np.sin(phi)], axis=-1)  # (p, 2)
    ang = 2.0 * np.pi * np.arange(n + 1) / n
    pieces = []
    for i in range(n):
        pts = []
        for a in (ang[i] - 0.1 * (ang[1] - ang[0]), ang[i + 1] + 0.1 * (ang[1] - ang[0])):
            pts.append(np.stack([sec[:, 0] * math.cos(a), sec[:, 0] * math.sin(a), sec[:, 1]], -1))
        pieces.append(np.concatenate(pts))
    return pieces


def _tube(
    knots: np.ndarray, tangents: np.ndarray, hw: float, ht: float, closed: bool
) -> list[np.ndarray]:
    """Convex pieces of a tube of elliptic cross-section (``hw`` along ``y``, ``ht`` in the
    path's plane) along a path in the ``x-z`` plane; consecutive pieces overlap."""
    y_axis = np.array([0.0, 1.0, 0.0])
    phi = 2.0 * np.pi * (np.arange(8) + 0.5) / 8
    sections = []
    for P, T in zip(knots, tangents, strict=True):
        N = np.cross(y_axis, T)
        N /= np.linalg.norm(N)
        sections.append(P + hw * np.cos(phi)[:, None] * y_axis + ht * np.sin(phi)[:, None] * N)
    lap = 0.25 * ht
    count = len(knots) if closed else len(knots) - 1
    pieces = []
    for k in range(count):
        k1 = (k + 1) % len(knots)
        start = sections[k] - (lap * tangents[k] if (closed or k > 0) else 0.0)
        end = sections[k1] + (lap * tangents[k1] if (closed or k1 < len(knots) - 1) else 0.0)
        pieces.append(np.concatenate([start, end]))
    return pieces


def _mug_radius(p: dict[str, Any], u: np.ndarray) -> np.ndarray:
    """Outer radius of the mug body at heights ``u = z / height`` in ``[0, 1]``."""
    R, prof = p["radius"], p["profile"]
    if prof == 0:
        return np.full_like(u, R)
    if prof == 1:
        return R * (1.0 - p["taper"]) + R * p["taper"] * u
    if prof == 2:
        return R * (1.0 - p["bulge"]) + R * p["bulge"] * np.sin(np.pi * u)
    return R * (1.0 - p["taper"]) + R * p["taper"] * u ** p["flare_exponent"]


def _mug_parts_v2(p: dict[str, Any]) -> list[np.ndarray]:
    H, w, tb = p["height"], p["wall"], p["bottom"]
    n = p["segments"]
    m = 1 if p["profile"] in (0, 1) else p["profile_segments"]
    u = np.linspace(0.0, 1.0, m + 1)
    r = _mug_radius(p, u)
    outer = np.stack([r, H * u], axis=-1)
    parts: list[np.ndarray] = []
    solid = bool(p["solid"])
    if solid:
        axis = np.stack([np.zeros(m + 1), H * u], axis=-1)  # a solid: wedges to the axis
        parts.extend(_revolved_pieces(outer, axis, n, lap=0.002))
    else:
        inner = np.stack([r - w, H * u], axis=-1)
        parts.extend(_revolved_pieces(outer, inner, n, lap=0.5 * w))
        rb_top = float(_mug_radius(p, np.array([tb / H]))[0])
        parts.append(np.concatenate([_ring(float(r[0]), n, 0.0), _ring(rb_top, n, tb)]))
    if p["rim"] == 1:
        if solid:
            rad = p["rim_bead"] + 0.001
            parts.extend(_bead(float(r[-1]) - rad, H - rad, rad, n))
        else:
            rad = 0.5 * w + p["rim_bead"]
            parts.extend(_bead(float(r[-1]) - 0.5 * w, H, rad, n))

    if p["handle"] == 0:
        return parts
    inset = 0.4 * w if not solid else 0.004
    hw, ht = 0.5 * p["handle_width"], 0.5 * p["handle_thickness"]

    def wall_x(z: np.ndarray) -> np.ndarray:
        # the polygon's face is inside its vertex at +x (a vertex sits at angle 0) at +-hw
        return (
            _mug_radius(p, np.clip(z / H, 0.0, 1.0))
            * math.cos(math.asin(min(hw / p["radius"], 0.9)))
            - inset
        )

    nh = p["handle_segments"]
    if p["handle"] == 1:
        z_lo, z_hi = p["handle_low"] * H, p["handle_high"] * H
        zc, b = 0.5 * (z_lo + z_hi), 0.5 * (z_hi - z_lo)
        a, e = p["handle_reach"] + inset, p["handle_exponent"]

        def path(t: np.ndarray) -> np.ndarray:
            th = -0.5 * np.pi + np.pi * t
            sn, cs = np.sin(th), np.clip(np.cos(th), 0.0, None)
            z = zc + b * np.sign(sn) * np.abs(sn) ** (2.0 / e)
            x = wall_x(z) + a * cs ** (2.0 / e)
            return np.stack([x, np.zeros_like(x), z], axis=-1)

        t = np.linspace(0.0, 1.0, nh + 1)
        knots = path(t)
        h = 1e-4
        tangents = path(np.clip(t + h, 0, 1)) - path(np.clip(t - h, 0, 1))
        closed = False
    else:
        zc = 0.5 * (p["handle_low"] + p["handle_high"]) * H
        rho = p["ring_radius"] + ht  # centreline radius
        zc = float(np.clip(zc, rho + ht, H - rho - ht)) if 2 * (rho + ht) < H else 0.5 * H
        cx = float(wall_x(np.array([zc]))[0]) + rho
        th = np.pi + 2.0 * np.pi * np.arange(nh) / nh  # starts at the wall
        knots = np.stack([cx + rho * np.cos(th), np.zeros_like(th), zc + rho * np.sin(th)], -1)
        tangents = np.stack([-np.sin(th), np.zeros_like(th), np.cos(th)], axis=-1)
        closed = True
    tangents = tangents / np.linalg.norm(tangents, axis=-1, keepdims=True)
    parts.extend(_tube(knots, tangents, hw, ht, closed))
    return parts


def _bowl_profile_v2(p: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Outer and inner wall knots ``(m + 1, 2)`` of ``(r, z)``, foot height included."""
    R = p["radius"]
    H = p["depth_ratio"] * R
    rb = p["foot_ratio"] * R
    w, m = p["wall"], p["profile_segments"]
    z0 = p["foot_height"] if p["foot"] else 0.0
    k = p["profile_exponent"]

    def curve(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if p["profile"] == 0:
            return rb + (R - rb) * (1.0 - (1.0 - t) ** k), H * t
        a = 0.5 * np.pi * t
        return rb + (R - rb) * np.sin(a), H * (1.0 - np.cos(a))

    dense = np.linspace(0.0, 1.0, 2001)
    r_d, z_d = curve(dense)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(r_d), np.diff(z_d)))])
    t = np.interp(np.linspace(0.0, arc[-1], m + 1), arc, dense)
    t[0], t[-1] = 0.0, 1.0
    r, z = curve(t)
    eps = 1e-4
    r2, z2 = curve(np.clip(t + eps, 0, 1))
    r1, z1 = curve(np.clip(t - eps, 0, 1))
    dr, dz = r2 - r1, z2 - z1
    norm = np.hypot(dr, dz)
    nr, nz = dz / norm, -dr / norm  # outward normal in the (r, z) plane
    outer = np.stack([r, z + z0], axis=-1)
    inner = np.stack([r - w * nr, z + z0 - w * nz], axis=-1)
    inner[0, 0] = min(inner[0, 0], r[0])
    return outer, inner


def _bowl_parts_v2(p: dict[str, Any]) -> list[np.ndarray]:
    n = p["segments"]
    outer, inner = _bowl_profile_v2(p)
    w = p["wall"]
    lap = 0.2 * w
    z0 = float(outer[0, 1])
    d = outer[1] - outer[0]
    o_up = outer[0] + d * min(0.25, lap / float(np.linalg.norm(d)))
    z_in = max(float(inner[0, 1]), z0 + 0.5 * w)
    parts = [
        np.concatenate(
            [
                _ring(float(outer[0, 0]), n, z0),
                _ring(float(inner[0, 0]), n, z_in),
                _ring(float(o_up[0]), n, float(o_up[1])),
            ]
        )
    ]
    parts.extend(_revolved_pieces(outer, inner, n, lap=lap))
    if p["foot"]:
        r_out = p["foot_position"] * float(outer[0, 0])
        r_in = max(r_out - p["foot_width"], 0.2 * r_out)
        top = z0 + 0.5 * min(w, float(inner[0, 1]) - z0)  # reaches into the bottom slab
        ang = 2.0 * np.pi * np.arange(n + 1) / n
        half = 0.1 * (ang[1] - ang[0])
        for i in range(n):
            pts = []
            for a in (ang[i] - half, ang[i + 1] + half):
                for rr in (r_in, r_out):
                    for zz in (0.0, top):
                        pts.append([rr * math.cos(a), rr * math.sin(a), zz])
            parts.append(np.asarray(pts, dtype=np.float64))
    if p["rim"]:
        rad = 0.5 * w + p["rim_bead"]
        mid = 0.5 * (outer[-1] + inner[-1])
        parts.extend(_bead(float(mid[0]), float(mid[1]), rad, n))
    return parts


def _pencil_parts_v2(p: dict[str, Any]) -> list[np.ndarray]:
    L, s = p["length"], p["width"]
    hexagonal = p["section"] == 0
    ns = 6 if hexagonal else p["round_segments"]
    rc = s / math.sqrt(3.0) if hexagonal else 0.5 * s / math.cos(math.pi / ns)
    phase = 0.0 if hexagonal else math.pi / ns  # hexagon: a flat face at the bottom
    zc = rc  # the lowest point is moved to z = 0 afterwards

    def section(x: float, r: float, n: int = ns, ph: float = phase) -> np.ndarray:
        a = ph + 2.0 * np.pi * np.arange(n) / n
        return np.stack([np.full(n, x), r * np.cos(a), zc + r * np.sin(a)], axis=-1)

    x0, x1 = -L / 2, L / 2
    front, back = p["front"], p["back"]
    x_front = x1 - p["tip_length"] if front in (0, 1) else x1
    x_back = x0 + p["eraser_length"] if back == 1 else x0
    parts = [np.concatenate([section(x_back, rc), section(x_front, rc)])]
    if front == 0:  # sharpened: a cone to a blunt point
        parts.append(
            np.concatenate(
                [section(x_front - 0.001, rc), section(x_front, rc), section(x1, p["tip_radius"])]
            )
        )
    elif front == 1:  # pen tip: a short taper to a narrow barrel, then the point
        neck = max(0.35 * rc, 2.0 * p["tip_radius"])
        x_neck = x_front + 0.6 * p["tip_length"]
        parts.append(
            np.concatenate(
                [section(x_front - 0.001, rc), section(x_front, rc), section(x_neck, neck)]
            )
        )
        parts.append(np.concatenate([section(x_neck - 0.0005, neck), section(x1, p["tip_radius"])]))
    if back == 1:  # ferrule + eraser, slightly inside the body's faces
        r_e = 0.92 * (s / 2.0)
        overlap = min(0.002, 0.5 * (x_front - x_back))
        parts.append(
            np.concatenate(
                [
                    section(x0, r_e, 12, math.pi / 12),
                    section(x_back + overlap, r_e, 12, math.pi / 12),
                ]
            )
        )
    elif back == 2:  # a cap, wider than the body
        r_cap = rc + p["cap_extra"]
        x_cap = x0 + p["cap_length"]
        parts.append(np.concatenate([section(x0, r_cap), section(x_cap, r_cap)]))
        if p["clip"]:  # a bar along the cap's top, joined to it at the back end
            top = zc + r_cap * math.cos(math.pi / ns)  # a flat face on top
            gap, th, cw = p["clip_gap"], p["clip_thickness"], 0.5 * p["clip_width"]
            xa, xb = x0 + 0.1 * p["cap_length"], x0 + 0.1 * p["cap_length"] + p["clip_length"]
            z_lo, z_hi = top + gap, top + gap + th
            bar = [[x, y, z] for x in (xa, xb) for y in (-cw, cw) for z in (z_lo, z_hi)]
            bridge = [
                [x, y, z]
                for x in (xa, xa + min(0.004, 0.3 * p["clip_length"]))
                for y in (-cw, cw)
                for z in (top - 0.5 * (r_cap - rc) - 0.0005, z_lo + 0.5 * th)
            ]
            parts.append(np.asarray(bar, dtype=np.float64))
            parts.append(np.asarray(bridge, dtype=np.float64))
    return parts


def _laptop_parts_v2(p: dict[str, Any]) -> list[np.ndarray]:
    W = p["width"]
    D = p["aspect"] * W
    tb, tf = p["thickness"], p["thickness"] * p["front_ratio"]
    tl = p["lid_thickness"]
    Dl = p["lid_depth_ratio"] * D
    th = math.radians(p["lid_angle_deg"])
    base = np.array(
        [
            [x, y, z]
            for x in (-D / 2, D / 2)
            for y in (-W / 2, W / 2)
            for z in (0.0, tb if x < 0 else tf)
        ],
        dtype=np.float64,
    )
    # lid: a box (u along the lid, v across its thickness) rotated about the hinge axis
    # along y; the axis sits 1 mm below the base's top so the lid always overlaps the base
    hinge = np.array([-D / 2 + tl / 2, 0.0, tb + tl / 2 - 0.001])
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
    # hinge barrel: a 12-gon prism along y around the axis, buried half in the base
    a = 2.0 * np.pi * np.arange(12) / 12
    ring = np.stack([hinge[0] + 0.5 * tl * np.cos(a), hinge[2] + 0.5 * tl * np.sin(a)], -1)
    barrel = np.array([[x, y, z] for x, z in ring for y in (-0.45 * W, 0.45 * W)])
    return [base, lid, barrel]


_BUILDERS_V2: dict[str, Callable[[dict[str, Any]], list[np.ndarray]]] = {
    "mug": _mug_parts_v2,
    "bowl": _bowl_parts_v2,
    "pencil": _pencil_parts_v2,
    "laptop": _laptop_parts_v2,
}


def build_parts_v2(category: str, params: dict[str, Any]) -> list[np.ndarray]:
    """The convex parts (each ``(V_i, 3)`` points, metres) of a generator-v2 object, moved
    so that its lowest point is at ``z = 0``."""
    parts = _BUILDERS_V2[category](params)
    z_min = min(float(pt[:, 2].min()) for pt in parts)
    return [pt - np.array([0.0, 0.0, z_min]) for pt in parts]
