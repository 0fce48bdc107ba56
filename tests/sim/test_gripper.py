from __future__ import annotations

import numpy as np
import trimesh

from equigrasp.sim import gripper as gr


def test_boxes_match_real_collision_mesh(fixtures):
    mesh = trimesh.load(fixtures / "gripper" / "franka_gripper_collision_mesh.stl", force="mesh")
    ours = sorted(tuple(b.lo) + tuple(b.hi) for b in gr.collision_boxes())
    real = sorted(tuple(np.r_[c.bounds[0], c.bounds[1]]) for c in mesh.split(only_watertight=False))
    assert len(real) == 3
    np.testing.assert_allclose(np.array(ours), np.array(real), atol=5e-4)


def test_control_points_match_graspnet(fixtures):
    cp = np.load(fixtures / "gripper" / "panda_control_points.npy")[:, :3]
    graspnet = np.array([[0, 0, 0], [0, 0, 0], cp[0], cp[1], cp[-2], cp[-1]])
    ours = gr.control_points()
    # GraspNet's x (0.0527) is 0.5 mm inside our pad centre (0.0532); y is ~6e-5.
    np.testing.assert_allclose(ours, graspnet, atol=1e-3)
    sym = gr.control_points(symmetric=True)
    np.testing.assert_allclose(sym[2:, 0], -ours[2:, 0])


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
    assert len(m.faces) > 0
    lo, hi = gr.gripper_mesh().bounds
    assert np.all(m.bounds[0] >= lo - 0.003) and np.all(m.bounds[1] <= hi + 0.003)
    assert gr.gripper_mesh().is_volume or len(gr.gripper_mesh().faces) == 36
