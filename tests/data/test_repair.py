from __future__ import annotations

import numpy as np
import pytest
import trimesh

from equigrasp.data.convex import convex_decomposition
from equigrasp.data.objects import make_object
from equigrasp.data.repair import (
    RepairConfig,
    deviation_stats,
    ensure_watertight,
    repair_mesh,
)
from equigrasp.sim.antipodal import AntipodalConfig, sample_antipodal
from equigrasp.sim.mujoco_sim import as_sim_object, evaluate_grasps
from tests.sim._punched import punched_mug

FAST = RepairConfig(deviation_samples=4000)


def test_punched_mug_is_filled_within_a_millimetre_of_the_intact_mug():
    intact, holed = punched_mug()
    assert not holed.is_watertight
    fixed, rep = repair_mesh(holed, FAST)
    assert fixed.is_watertight and fixed.is_volume
    assert rep.method == "fill" and rep.holes_filled >= 3 and rep.remeshed_components == 0
    # against the mug before the holes were punched, both directions
    dev = deviation_stats(intact, fixed, 5000)
    assert dev["to_repaired_max"] < 1e-3 and dev["to_original_max"] < 1e-3
    assert fixed.volume == pytest.approx(intact.volume, rel=0.01)
    # the report's own check (original = the holed mesh) holds too
    assert rep.deviation["to_repaired_max"] <= rep.config["tolerance"]


def test_punched_mug_simulates_like_the_intact_mug(tmp_path, monkeypatch):
    monkeypatch.setenv("EQUIGRASP_CACHE", str(tmp_path))
    obj = make_object("mug", 0)
    intact, holed = punched_mug()
    cs = sample_antipodal(intact, 8, seed=0, config=AntipodalConfig(cone_deg=40.0))
    ref = evaluate_grasps(obj, cs.grasps)  # the exact convex parts of the generator
    got = evaluate_grasps(holed, cs.grasps)  # repaired inside, then decomposed
    assert got.success.any()
    # the repair is within 0.02 mm of the intact mug: every outcome is the same
    np.testing.assert_array_equal(got.success, ref.success)
    np.testing.assert_array_equal(got.reason, ref.reason)
    # a non-watertight mesh also goes through the repair in the decomposition itself
    assert len(convex_decomposition(holed)) == len(convex_decomposition(ensure_watertight(holed)))


def _box_with_hole() -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
    box = trimesh.creation.box(extents=(0.04, 0.03, 0.02))
    box = trimesh.Trimesh(
        *trimesh.remesh.subdivide_to_size(box.vertices, box.faces, 0.004), process=True
    )
    c = box.triangles_center
    hole = (c[:, 2] > 0.0099) & (np.abs(c[:, 0]) < 0.006) & (np.abs(c[:, 1]) < 0.006)
    return box, trimesh.Trimesh(box.vertices, box.faces[~hole], process=False)


def test_remesh_closes_a_hole_within_tolerance():
    intact, holed = _box_with_hole()
    assert not holed.is_watertight
    fixed, rep = repair_mesh(holed, RepairConfig(method="remesh", deviation_samples=4000))
    assert fixed.is_volume and rep.method == "remesh" and rep.remeshed_components == 1
    assert rep.deviation["to_repaired_max"] <= 1e-3
    dev = deviation_stats(intact, fixed, 4000)  # the hole in a flat face: closed flat
    assert dev["to_repaired_max"] < 1e-3 and dev["to_original_max"] < 1e-3
    assert fixed.volume == pytest.approx(intact.volume, rel=0.03)
    assert len(fixed.faces) < 5000  # simplified, not one triangle per grid cell


def test_slivers_debris_and_flipped_faces():
    box = trimesh.creation.box(extents=(0.04, 0.03, 0.02))
    v, f = np.asarray(box.vertices), np.asarray(box.faces).copy()
    f[:3] = f[:3, ::-1]  # three flipped faces
    # a zero-volume sliver (two opposite triangles) on the surface, and far debris
    sl = np.array([[0.02, 0.0, 0.0], [0.02, 0.01, 0.0], [0.02, 0.0, 0.005]])
    debris = np.array([[0.2, 0.2, 0.2], [0.2001, 0.2, 0.2], [0.2, 0.2001, 0.2]])
    verts = np.concatenate([v, sl, debris])
    n = len(v)
    faces = np.concatenate(
        [f, [[n, n + 1, n + 2], [n, n + 2, n + 1]], [[n + 3, n + 4, n + 5], [n + 3, n + 5, n + 4]]]
    )
    mesh = trimesh.Trimesh(verts, faces, process=False)
    assert not mesh.is_volume
    fixed, rep = repair_mesh(mesh, FAST)
    assert fixed.is_volume
    assert rep.method == "clean" and rep.removed_faces == 4
    assert fixed.volume == pytest.approx(box.volume, rel=1e-9)


def test_overlapping_bodies_are_united():
    a = trimesh.creation.box(extents=(0.04, 0.02, 0.02))
    b = trimesh.creation.box(extents=(0.02, 0.04, 0.02))
    both = trimesh.util.concatenate([a, b])  # two closed bodies crossing each other
    both.faces = both.faces[:-1]  # and one hole, so it is not a volume
    fixed, rep = repair_mesh(both, FAST)
    assert fixed.is_volume and rep.components == 2 and rep.holes_filled == 1
    expected = 2 * 0.04 * 0.02 * 0.02 - 0.02 * 0.02 * 0.02  # union (a cross)
    assert fixed.volume == pytest.approx(expected, rel=1e-6)


def test_a_closed_volume_is_returned_unchanged():
    box = trimesh.creation.box(extents=(0.04, 0.03, 0.02))
    fixed, rep = repair_mesh(box)
    assert fixed is box and rep.method == "none" and rep.deviation == {}
    assert ensure_watertight(box) is box
    assert as_sim_object(box).parts[0].shape == (8, 3)


def test_unrepairable_and_bad_settings_fail_in_one_line():
    sheet = trimesh.Trimesh(
        [[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0], [0.05, 0.05, 0]], [[0, 1, 2], [1, 3, 2]]
    )
    with pytest.raises(ValueError, match="repair failed") as e:
        repair_mesh(sheet, FAST)
    assert "\n" not in str(e.value)
    _intact, holed = punched_mug()
    with pytest.raises(ValueError, match="tolerance"):
        repair_mesh(holed, RepairConfig(tolerance=0.0))
    with pytest.raises(ValueError, match="method"):
        repair_mesh(holed, RepairConfig(method="magic"))
    with pytest.raises(ValueError, match="empty"):
        repair_mesh(trimesh.Trimesh())
