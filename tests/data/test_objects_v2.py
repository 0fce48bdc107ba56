"""Generator v2: deterministic, watertight, within its ranges, and spanning each category."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from equigrasp.data.objects import CATEGORIES, make_object
from equigrasp.data.objects_v2 import (
    CHOICES_V2,
    PARAM_RANGES_V2,
    sample_params_v2,
    validate_params_v2,
)

SEEDS = range(12)


@pytest.mark.parametrize("category", CATEGORIES)
def test_watertight_one_body_on_the_table_params_in_range(category: str) -> None:
    for seed in SEEDS:
        obj = make_object(category, seed, generator=2)
        m = obj.mesh
        assert m.is_watertight and m.is_winding_consistent, obj.name
        assert m.body_count == 1, obj.name
        # the union holds its largest part and at most all of them
        hulls = [ConvexHull(part).volume for part in obj.parts]
        assert max(hulls) - 1e-12 <= m.volume <= sum(hulls) + 1e-12, obj.name
        assert abs(m.bounds[0, 2]) < 1e-12, "objects rest on z = 0"
        assert obj.params["generator"] == 2
        for key, (lo, hi) in PARAM_RANGES_V2[category].items():
            assert lo <= obj.params[key] <= hi, (obj.name, key, obj.params[key])
        for key, (values, _) in CHOICES_V2[category].items():
            assert obj.params[key] in values, (obj.name, key)


@pytest.mark.parametrize("category", CATEGORIES)
def test_deterministic_from_seed_and_rebuilt_from_params(category: str) -> None:
    a = make_object(category, 3, generator=2)
    b = make_object(category, 3, generator=2)
    assert a.params == b.params
    assert a.mesh.vertices.tobytes() == b.mesh.vertices.tobytes()
    # through JSON, as the benchmark stores them
    c = make_object(category, params=json.loads(json.dumps(a.params)), seed=3)
    assert c.mesh.vertices.tobytes() == a.mesh.vertices.tobytes()
    assert [p.tobytes() for p in c.parts] == [p.tobytes() for p in a.parts]
    # generator 1 with the same seed is another object
    assert make_object(category, 3).params != a.params


def test_the_ranges_are_spanned() -> None:
    """Over 60 seeds each category reaches both ends of its headline ranges."""
    seeds = range(60)
    mugs = [sample_params_v2("mug", s) for s in seeds]
    widths = [2 * p["radius"] for p in mugs]
    assert min(widths) < 0.06 and max(widths) > 0.09  # some wider than the 80 mm opening
    assert {p["profile"] for p in mugs} == {0, 1, 2, 3}
    assert {p["handle"] for p in mugs} == {0, 1, 2}
    assert {p["solid"] for p in mugs} == {0, 1}
    bowls = [sample_params_v2("bowl", s) for s in seeds]
    assert min(p["radius"] for p in bowls) < 0.06 and max(p["radius"] for p in bowls) > 0.12
    assert min(p["depth_ratio"] for p in bowls) < 0.25 < 0.75 < max(p["depth_ratio"] for p in bowls)
    pens = [sample_params_v2("pencil", s) for s in seeds]
    assert min(p["width"] for p in pens) < 0.007 and max(p["width"] for p in pens) > 0.019
    assert {p["front"] for p in pens} == {0, 1, 2} and {p["back"] for p in pens} == {0, 1, 2}
    laptops = [sample_params_v2("laptop", s) for s in seeds]
    angles = [p["lid_angle_deg"] for p in laptops]
    assert min(angles) < 20.0 and max(angles) > 160.0


def test_mug_geometry_follows_its_params() -> None:
    for seed in SEEDS:
        obj = make_object("mug", seed, generator=2)
        m, p = obj.mesh, obj.params
        assert m.extents[2] == pytest.approx(
            p["height"] + (p["rim_bead"] + 0.5 * p["wall"] if p["rim"] and not p["solid"] else 0),
            abs=1e-3,
        )
        # the body spans y (the handle lies in the x-z plane): at most the largest radius
        assert m.extents[1] / 2 <= p["radius"] + (p["rim_bead"] + 1e-3 if p["rim"] else 0) + 1e-9
        assert m.extents[1] / 2 >= p["radius"] * math.cos(math.pi / p["segments"]) * 0.7
        # looking down the axis: a hollow mug shows its inner bottom, a solid one its top
        loc, _, _ = m.ray.intersects_location([[0.0, 0.0, 1.0]], [[0.0, 0.0, -1.0]])
        top_hit = float(loc[:, 2].max())
        if p["solid"]:
            assert top_hit == pytest.approx(p["height"], abs=1e-6)
        else:
            assert top_hit == pytest.approx(p["bottom"], abs=1e-3)
        # a handle sticks out along +x beyond the body
        stick_out = m.bounds[1, 0] - p["radius"]
        if p["handle"] == 0:
            assert stick_out < 0.005
        else:
            assert stick_out > 0.01


def test_laptop_lid_angle() -> None:
    for seed in SEEDS:
        obj = make_object("laptop", seed, generator=2)
        p = obj.params
        lid = obj.parts[1]
        # the lid's long direction in the x-z plane is at lid_angle_deg from +x
        xz = lid[:, [0, 2]] - lid[:, [0, 2]].mean(axis=0)
        _, _, vt = np.linalg.svd(xz)
        axis = vt[0] if vt[0][1] >= 0 else -vt[0]
        ang = math.degrees(math.atan2(axis[1], axis[0]))
        if ang < 0:
            ang += 180.0
        diff = abs(ang - p["lid_angle_deg"]) % 180.0
        assert min(diff, 180.0 - diff) < 0.5, (seed, ang, p["lid_angle_deg"])
        assert obj.mesh.extents[1] == pytest.approx(p["width"], abs=1e-9)


def test_pencil_width_and_length() -> None:
    for seed in SEEDS:
        obj = make_object("pencil", seed, generator=2)
        m, p = obj.mesh, obj.params
        assert m.extents[0] == pytest.approx(p["length"], abs=1e-9)
        cap = p["cap_extra"] * 2 if p["back"] == 2 else 0.0
        clip = p["clip_gap"] + p["clip_thickness"] if p["back"] == 2 and p["clip"] else 0.0
        assert p["width"] - 1e-9 <= m.extents[1] <= p["width"] / math.cos(math.pi / 6) + cap + 1e-9
        assert m.extents[2] <= p["width"] / math.cos(math.pi / 6) + cap + clip + 1e-9


def test_bad_v2_params_are_refused() -> None:
    p = sample_params_v2("mug", 0)
    with pytest.raises(ValueError, match="outside"):
        make_object("mug", params={**p, "radius": 1.0})
    with pytest.raises(ValueError, match="handle"):
        make_object("mug", params={**p, "handle": 7})
    with pytest.raises(ValueError, match="missing"):
        validate_params_v2("mug", {k: v for k, v in p.items() if k != "wall"})
    with pytest.raises(ValueError, match="generator"):
        make_object("mug", 0, generator=3)
