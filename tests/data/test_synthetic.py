"""Analytic antipodal grasps: geometry of the grasps and collision-free gripper poses."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from equigrasp.data.objects import make_object
from equigrasp.data.synthetic import (
    FINGER_BOX,
    GRASP_DEPTH,
    MAX_OPENING,
    PALM_BOX,
    antipodal_grasps,
    gripper_collides,
    synthetic_record,
)


@pytest.mark.parametrize(("category", "seed"), [("pencil", 0), ("mug", 1)])
def test_antipodal_grasps(category: str, seed: int) -> None:
    obj = make_object(category, seed)
    g = antipodal_grasps(obj.mesh, 60, rng=0)
    assert g.shape == (60, 4, 4) and g.dtype == np.float64
    R = g[:, :3, :3]
    np.testing.assert_allclose(
        np.transpose(R, (0, 2, 1)) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-9
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    # the grasp centre lies inside the object, within half the opening of the surface
    centres = (g @ np.array([0.0, 0.0, GRASP_DEPTH, 1.0]))[:, :3]
    assert obj.mesh.contains(centres).all()
    _, dist, _ = trimesh.proximity.closest_point(obj.mesh, centres)
    assert dist.max() < 0.04
    # the centre is the midpoint of the two contacts: along +x and -x the closing axis
    # leaves the object at the same distance, half the contact width (< half the opening)
    x = g[:, :3, 0]
    hits = []
    for direction in (x, -x):
        loc, idx, _ = obj.mesh.ray.intersects_location(centres, direction, multiple_hits=False)
        assert sorted(idx) == list(range(len(g)))
        hits.append(np.linalg.norm(loc[np.argsort(idx)] - centres, axis=1))
    np.testing.assert_allclose(hits[0], hits[1], rtol=0, atol=1e-7)
    assert (hits[0] > 0.0005).all() and (2 * hits[0] < MAX_OPENING - 0.004).all()
    dense = trimesh.sample.sample_surface(obj.mesh, 20000, seed=9)[0]
    assert gripper_collides(g, dense).mean() < 0.1  # collision-free up to point spacing
    np.testing.assert_array_equal(g, antipodal_grasps(obj.mesh, 60, rng=0))


def test_gripper_collides_boxes() -> None:
    pose = np.eye(4)[None]
    inside = [(PALM_BOX[0] + PALM_BOX[1]) / 2, (FINGER_BOX[0] + FINGER_BOX[1]) / 2]
    between = np.array([[0.0, 0.0, GRASP_DEPTH]])  # between the fingers: no collision
    assert not gripper_collides(pose, between)[0]
    for p in inside:
        assert gripper_collides(pose, p[None])[0]
        assert gripper_collides(pose, (p * [-1, 1, 1])[None])[0]
    moved = np.eye(4)[None].copy()
    moved[0, :3, 3] = [1.0, 0.0, 0.0]
    assert not gripper_collides(moved, inside[0][None])[0]


def test_synthetic_record_and_bad_mesh() -> None:
    rec = synthetic_record("pencil", 2, n_grasps=20)
    assert rec.name == "pencil_000002" and rec.category == "pencil"
    assert rec.grasps.shape == (20, 4, 4) and rec.source == "synthetic"
    obj = make_object("pencil", 2)
    assert rec.grasps.tobytes() == antipodal_grasps(obj.mesh, 20, rng=2).tobytes()
    assert rec.meta["params"] == obj.params
    broken = make_object("pencil", 0).mesh.copy()
    broken.update_faces(np.arange(len(broken.faces)) > 0)
    with pytest.raises(ValueError, match=r"watertight"):
        antipodal_grasps(broken, 5)
