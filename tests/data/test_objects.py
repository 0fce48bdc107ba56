"""Procedural objects: watertight unions of convex parts, realistic sizes, determinism."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from equigrasp.data.objects import CATEGORIES, PARAM_RANGES, make_object, sample_params

SEEDS = range(10)
EULER = {"mug": 0, "bowl": 2, "laptop": 2, "pencil": 2}  # the mug handle makes genus 1


def _first_hit_down(mesh: trimesh.Trimesh, x: float, y: float) -> float:
    loc, _, _ = mesh.ray.intersects_location([[x, y, 1.0]], [[0.0, 0.0, -1.0]])
    return float(loc[:, 2].max())


@pytest.mark.parametrize("category", CATEGORIES)
def test_watertight_one_body_and_params_in_range(category: str) -> None:
    for seed in SEEDS:
        obj = make_object(category, seed)
        m = obj.mesh
        assert m.is_watertight and m.is_winding_consistent, obj.name
        assert m.body_count == 1, obj.name
        assert m.euler_number == EULER[category], obj.name
        # the union holds its largest part and at most all of them
        hulls = [ConvexHull(part).volume for part in obj.parts]
        assert max(hulls) - 1e-12 <= m.volume <= sum(hulls) + 1e-12, obj.name
        assert abs(m.bounds[0, 2]) < 1e-12, "objects rest on z = 0"
        for key, (lo, hi) in PARAM_RANGES[category].items():
            assert lo <= obj.params[key] <= hi, (obj.name, key)


def test_mug_sizes_open_top_and_handle() -> None:
    for seed in SEEDS:
        obj = make_object("mug", seed)
        m, p = obj.mesh, obj.params
        # the handle is in the x-z plane: y spans the body only, whose 24-gon rim (a vertex
        # at 90 deg) has the largest radius; the handle lies within the height
        assert m.extents[1] / 2 == pytest.approx(p["radius"], abs=1e-9)
        assert m.extents[2] == pytest.approx(p["height"], abs=1e-9)
        # handle: sticks out along +x by roughly the reach
        assert m.bounds[1, 0] - p["radius"] == pytest.approx(
            p["handle_reach"] + p["handle_thickness"] / 2, abs=4e-3
        )
        assert -m.bounds[0, 0] == pytest.approx(p["radius"], abs=1e-9)  # the rim vertex at 180
        # open top, closed bottom: looking down the axis we first hit the inner bottom
        assert _first_hit_down(m, 0.0, 0.0) == pytest.approx(p["bottom"], abs=1e-6)


def test_bowl_sizes_and_hollow() -> None:
    for seed in SEEDS:
        obj = make_object("bowl", seed)
        m, p = obj.mesh, obj.params
        # the rim is the widest ring of the 20-gon (vertices at 0, 90, 180 and 270 deg)
        np.testing.assert_allclose(m.extents[:2] / 2, p["radius"], rtol=0, atol=1e-9)
        assert m.extents[2] == pytest.approx(p["height"], abs=1e-9)
        # hollow: the inner bottom is at most a wall thickness above z = 0
        assert 0.0 < _first_hit_down(m, 0.0, 0.0) <= p["wall"] + 1e-9
        # the rim is a thin wall: a horizontal ray at 90 % height crosses it in ~wall
        z = 0.9 * p["height"]
        loc, _, _ = m.ray.intersects_location([[1.0, 0.0, z]], [[-1.0, 0.0, 0.0]])
        xs = np.sort(loc[:, 0])[::-1]
        assert len(xs) == 4, "outer wall, inner wall, inner wall, outer wall"
        assert p["wall"] * 0.9 <= xs[0] - xs[1] <= 2.0 * p["wall"]


def test_laptop_sizes_and_lid_angle() -> None:
    for seed in SEEDS:
        obj = make_object("laptop", seed)
        m, p = obj.mesh, obj.params
        assert m.extents[1] == pytest.approx(p["width"], abs=1e-9)  # hinge direction
        assert _first_hit_down(m, p["depth"] / 4, 0.0) == pytest.approx(p["thickness"])
        lid = obj.parts[1][:, [0, 2]]
        _, _, vt = np.linalg.svd(lid - lid.mean(axis=0))
        axis = vt[0] if vt[0][1] > 0 else -vt[0]
        angle = math.degrees(math.atan2(axis[1], axis[0]))
        assert angle == pytest.approx(p["lid_angle_deg"], abs=0.5)
        # the lid, a box (lid_depth_ratio x depth by lid_ratio x thickness) turned by the
        # lid angle about the hinge (-depth/2 + lid thickness/2, thickness): x-z bounds
        tb, tl = p["thickness"], p["lid_ratio"] * p["thickness"]
        th = math.radians(p["lid_angle_deg"])
        u = np.array([-tl / 2, p["lid_depth_ratio"] * p["depth"]])[:, None]
        v = np.array([-tl / 2, tl / 2])[None, :]
        x = -p["depth"] / 2 + tl / 2 + u * math.cos(th) - v * math.sin(th)
        z = tb + u * math.sin(th) + v * math.cos(th)
        x_lo, x_hi = min(x.min(), -p["depth"] / 2), max(x.max(), p["depth"] / 2)
        np.testing.assert_allclose(m.bounds[:, [0, 2]], [[x_lo, 0.0], [x_hi, z.max()]], atol=1e-9)


def test_pencil_hexagonal_with_tip() -> None:
    for seed in SEEDS:
        obj = make_object("pencil", seed)
        m, p = obj.mesh, obj.params
        assert m.extents[0] == pytest.approx(p["length"], abs=1e-9)
        assert m.extents[2] == pytest.approx(p["width"], abs=1e-9)  # across flats, on a flat
        assert m.extents[1] == pytest.approx(m.extents[2] * 2 / math.sqrt(3), rel=1e-6)
        body = obj.parts[0]
        assert len(body) == 12  # two hexagons
        r = np.hypot(body[:, 1], body[:, 2] - p["width"] / 2)
        np.testing.assert_allclose(r, p["width"] / math.sqrt(3), rtol=1e-9)
        tip = m.vertices[m.vertices[:, 0] > m.bounds[1, 0] - 1e-9]
        assert np.hypot(tip[:, 1], tip[:, 2] - p["width"] / 2).max() <= p["tip_radius"] + 1e-9


@pytest.mark.parametrize("category", CATEGORIES)
def test_parts_are_convex_and_their_union_is_the_mesh(category: str) -> None:
    obj = make_object(category, 3)
    total = 0.0
    for part in obj.parts:
        assert part.dtype == np.float64 and part.ndim == 2 and part.shape[1] == 3
        hull = ConvexHull(part)
        assert len(hull.vertices) == len(part), "every stored vertex is extreme"
        assert hull.volume > 1e-10
        total += hull.volume
        # each part lies inside the union (signed distance >= 0 inside)
        sd = trimesh.proximity.signed_distance(obj.mesh, part)
        assert sd.min() > -1e-7
    assert obj.mesh.volume <= total + 1e-12
    # the mesh's volume is the union's: a Monte Carlo estimate from the parts' half-spaces
    lo, hi = obj.mesh.bounds
    pts = np.random.default_rng(0).uniform(lo, hi, size=(100_000, 3))
    in_union = np.zeros(len(pts), dtype=bool)
    for part in obj.parts:
        eq = ConvexHull(part).equations
        in_union |= np.all(pts @ eq[:, :3].T + eq[:, 3] <= 0.0, axis=1)
    box, frac = float(np.prod(hi - lo)), in_union.mean()
    se = box * np.sqrt(frac * (1 - frac) / len(pts))
    assert abs(box * frac - obj.mesh.volume) < 4 * se, (box * frac, obj.mesh.volume, se)
    # ... and every vertex of the union lies on or in some part
    verts = obj.mesh.vertices
    inside_any = np.zeros(len(verts), dtype=bool)
    for part in obj.parts:
        eq = ConvexHull(part).equations
        inside_any |= np.all(verts @ eq[:, :3].T + eq[:, 3] <= 1e-9, axis=1)
    assert inside_any.all()


@pytest.mark.parametrize("category", CATEGORIES)
def test_deterministic_from_seed_and_from_params(category: str) -> None:
    a, b = make_object(category, 7), make_object(category, 7)
    assert a.name == f"{category}_000007"
    assert a.params == b.params
    assert len(a.parts) == len(b.parts)
    assert all(x.tobytes() == y.tobytes() for x, y in zip(a.parts, b.parts, strict=True))
    assert a.mesh.vertices.tobytes() == b.mesh.vertices.tobytes()
    assert a.mesh.faces.tobytes() == b.mesh.faces.tobytes()
    params = json.loads(json.dumps(a.params))  # JSON-serialisable, exact round trip
    c = make_object(category, params=params)
    assert all(x.tobytes() == y.tobytes() for x, y in zip(a.parts, c.parts, strict=True))
    assert a.mesh.vertices.tobytes() == c.mesh.vertices.tobytes()
    assert c.seed == -1 and c.name.startswith(f"{category}_p")
    d = make_object(category, 8)
    assert d.params != a.params


def test_bad_input() -> None:
    with pytest.raises(ValueError, match=r"unknown object category"):
        make_object("teapot", 0)
    with pytest.raises(ValueError, match=r"unknown object category"):
        sample_params("Mug", 0)
    with pytest.raises(ValueError, match=r"seed"):
        sample_params("mug", -1)
    params = sample_params("mug", 0)
    bad = dict(params)
    del bad["radius"]
    with pytest.raises(ValueError, match=r"missing"):
        make_object("mug", params=bad)
    with pytest.raises(ValueError, match=r"unknown"):
        make_object("mug", params={**params, "colour": 1.0})
    with pytest.raises(ValueError, match=r"positive"):
        make_object("mug", params={**params, "height": -0.1})
    with pytest.raises(ValueError, match=r"handle"):
        make_object("mug", params={**params, "handle_low": 0.9})


def test_mug_handle_does_not_poke_into_the_cup() -> None:
    for seed in range(5):
        obj = make_object("mug", seed)
        p, n = obj.params, obj.params["segments"]
        for frac in (0.2, 0.5, 0.8):
            z = frac * p["height"]
            loc, _, _ = obj.mesh.ray.intersects_location([[0.0, 0.0, z]], [[1.0, 0.0, 0.0]])
            r_bottom = p["radius"] * (1 - p["taper"])
            r_in = r_bottom + (p["radius"] - r_bottom) * frac - p["wall"]
            assert loc[:, 0].min() >= r_in * math.cos(math.pi / n) - 1e-9


def test_same_object_in_a_fresh_process() -> None:
    import hashlib
    import subprocess
    import sys

    code = (
        "import hashlib\nfrom equigrasp.data.objects import make_object\n"
        "o = make_object('mug', 5)\n"
        "print(hashlib.sha1(o.mesh.vertices.tobytes() + o.parts[-1].tobytes()).hexdigest())"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.strip()
    o = make_object("mug", 5)
    assert out == hashlib.sha1(o.mesh.vertices.tobytes() + o.parts[-1].tobytes()).hexdigest()
