"""The box model of the Panda hand against the real gripper files (and their stand-ins)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from equigrasp import gripper as gr
from tests.standins import write_gripper_files


def _check_boxes(stl: Path) -> None:
    """Our palm and finger boxes are the bounds of the mesh's three bodies (0.5 mm)."""
    mesh = trimesh.load(stl, force="mesh")
    ours = sorted(tuple(b.lo) + tuple(b.hi) for b in gr.collision_boxes())
    real = sorted(tuple(np.r_[c.bounds[0], c.bounds[1]]) for c in mesh.split(only_watertight=False))
    assert len(real) == 3
    np.testing.assert_allclose(np.array(ours), np.array(real), atol=5e-4)


def _check_control_points(npy: Path) -> None:
    cp = np.load(npy)[:, :3]
    graspnet = np.array([[0, 0, 0], [0, 0, 0], cp[0], cp[1], cp[-2], cp[-1]])
    ours = gr.control_points()
    np.testing.assert_allclose(ours, graspnet, atol=1e-7)  # GraspNet's own coordinates
    sym = gr.control_points(symmetric=True)
    np.testing.assert_allclose(sym[:2], ours[:2])
    np.testing.assert_allclose(sym[2:], ours[2:] * [-1.0, -1.0, 1.0])


def test_boxes_match_real_collision_mesh(fixtures: Path) -> None:
    _check_boxes(fixtures / "gripper" / "franka_gripper_collision_mesh.stl")


def test_boxes_match_standin_collision_mesh(tmp_path: Path) -> None:
    stl, _ = write_gripper_files(tmp_path)
    _check_boxes(stl)


def test_control_points_match_graspnet(fixtures: Path) -> None:
    _check_control_points(fixtures / "gripper" / "panda_control_points.npy")


def test_control_points_match_standin(tmp_path: Path) -> None:
    _, npy = write_gripper_files(tmp_path)
    cp = np.load(npy)
    assert cp.shape == (20, 4) and cp.dtype == np.float32 and (cp[:, 3] == 1).all()
    _check_control_points(npy)


def test_box_geometry_numbers():
    palm, right, left = gr.collision_boxes()
    assert palm.hi[2] == 0.066
    # opening between the pads is ~0.08 and the grasp centre lies between them
    assert abs((right.lo[0] - left.hi[0]) - 0.0798) < 1e-9
    assert right.lo[2] < gr.GRASP_CENTER_Z < right.hi[2]
    r2, l2 = gr.finger_boxes(0.02)
    assert abs(r2.lo[0] - 0.01) < 1e-12 and abs(l2.hi[0] + 0.01) < 1e-12


def test_points_in_gripper():
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    local = np.array([[0, 0, gr.GRASP_CENTER_Z], [0, 0, 0.0], [0.05, 0, 0.09], [0.2, 0, 0]])
    pts = local + T[:3, 3]
    counts = gr.points_in_gripper(pts, T[None])
    assert counts.tolist() == [2]  # palm point + finger point; centre and far point free
    assert gr.points_in_gripper(pts[:1], T[None], margin=0.0).tolist() == [0]


def test_marker_mesh_small_and_in_bounds():
    m = gr.gripper_marker()
    # four 8-sided cylinders (8 + 8 cap triangles and 16 side triangles each)
    assert len(m.faces) == 4 * 32
    # from the hand base to the fingertips, the fingers at the pad centres (+- radius)
    x, r = (gr.FINGER_BOX.lo[0] + gr.FINGER_BOX.hi[0]) / 2, 0.002
    np.testing.assert_allclose(m.bounds, [[-x - r, -r, 0.0], [x + r, r, gr.FINGER_BOX.hi[2]]])
    lo, hi = gr.gripper_mesh().bounds
    assert np.all(m.bounds[0] >= lo) and np.all(m.bounds[1] <= hi)


def test_gripper_mesh_is_the_three_boxes():
    for opening in (None, 0.02):
        mesh = gr.gripper_mesh(opening)
        boxes = gr.collision_boxes(opening)
        assert len(mesh.faces) == 3 * 12
        bodies = mesh.split(only_watertight=True)
        got = sorted(tuple(np.r_[b.bounds[0], b.bounds[1]]) for b in bodies)
        want = sorted(tuple(b.lo) + tuple(b.hi) for b in boxes)
        np.testing.assert_allclose(got, want, atol=1e-15)
        volume = sum(float(np.prod(np.subtract(b.hi, b.lo))) for b in boxes)
        assert mesh.volume == pytest.approx(volume, rel=1e-12)
