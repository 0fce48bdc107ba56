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


def _random_poses(rng: np.random.Generator, n: int, spread: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=rng).as_matrix()
    T[:, :3, 3] = spread * rng.standard_normal((n, 3))
    return T


def _sphere_view(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points of the half of a 0.1 m sphere at the origin seen from (0, 0, 0.8)."""
    cam = np.array([0.0, 0.0, 0.8])
    d = rng.standard_normal((8 * n, 3))
    p = 0.1 * d / np.linalg.norm(d, axis=1, keepdims=True)
    seen = p[np.einsum("ij,ij->i", p, cam - p) > 0][:n]  # the part facing the camera
    return seen, cam


@pytest.mark.parametrize(("n", "mean_err", "max_err"), [(512, 0.06, 0.35), (3000, 0.03, 0.12)])
def test_hidden_hand_share_against_the_exact_sphere(n: int, mean_err: float, max_err: float):
    """Each grid cell of the hand is behind a seen sphere exactly when the camera ray to it
    enters the sphere more than the slack before the cell: the shares agree with that up to
    the cells near the outline, which the search disc widens (more at 512 points, the
    partial model's count, than at 3000)."""
    rng = np.random.default_rng(0)
    seen, cam = _sphere_view(rng, n)
    grasps = _random_poses(rng, 300, 0.08)
    got = gr.hidden_hand_share(seen, cam, grasps)
    cells = np.einsum("gij,pj->gpi", grasps[:, :3, :3], gr._box_grid()) + grasps[:, None, :3, 3]
    ray = cells - cam
    dist = np.linalg.norm(ray, axis=-1)
    u = ray / dist[..., None]
    b = np.einsum("gpi,i->gp", u, cam)
    disc = b**2 - (cam @ cam - 0.1**2)
    enter = np.where(disc > 0, -b - np.sqrt(np.maximum(disc, 0.0)), np.inf)
    want = (enter < dist - gr.HIDDEN_SLACK).mean(1)
    assert 0.05 < want.mean() < 0.6 and want.max() > 0.3  # the test sees hidden and clear cells
    err = got - want
    assert np.abs(err).mean() < mean_err and abs(err.mean()) < mean_err
    assert np.abs(err).max() < max_err


def test_hidden_hand_share_moves_with_the_scene_and_checks_input():
    rng = np.random.default_rng(1)
    seen, cam = _sphere_view(rng, 2000)
    grasps = _random_poses(rng, 20, 0.08)
    T = _random_poses(rng, 1, 0.5)[0]
    R, t = T[:3, :3], T[:3, 3]
    moved = gr.hidden_hand_share(seen @ R.T + t, R @ cam + t, T @ grasps)
    cell = 1.0 / len(gr._box_grid())  # a cell on a ray's edge may flip by rounding
    np.testing.assert_allclose(moved, gr.hidden_hand_share(seen, cam, grasps), atol=cell + 1e-12)
    assert gr.hidden_hand_share(seen, cam, np.zeros((0, 4, 4))).shape == (0,)
    far = np.eye(4)[None].copy()
    far[0, :3, 3] = (0.0, 0.0, 0.6)  # between the camera and the sphere: seen empty
    assert gr.hidden_hand_share(seen, cam, far)[0] == 0.0
    with pytest.raises(ValueError, match="camera must be 3 finite"):
        gr.hidden_hand_share(seen, [0.0, np.nan, 1.0], grasps)
    d = rng.standard_normal((500, 3))
    with pytest.raises(ValueError, match="surround"):  # a whole sphere round the camera
        gr.hidden_hand_share(d / np.linalg.norm(d, axis=1, keepdims=True), np.zeros(3), grasps)
    with pytest.raises(ValueError, match="points must be"):
        gr.hidden_hand_share(seen[:1], cam, grasps)
    with pytest.raises(ValueError, match="points: not all finite"):
        gr.hidden_hand_share(np.r_[seen, [[np.nan, 0.0, 0.0]]], cam, grasps)
    with pytest.raises(ValueError, match="median spacing is 0"):
        gr.hidden_hand_share(np.repeat(seen[:10], 5, axis=0), cam, grasps)


def _plain_density(grasps: np.ndarray, among: np.ndarray, leave_out: bool) -> np.ndarray:
    """The reference: pair by pair, the flip as a second pose, the angle from scipy."""
    from scipy.spatial.transform import Rotation

    flip = np.diag([-1.0, -1.0, 1.0])
    out = []
    for i, a in enumerate(grasps):
        ks = []
        for j, b in enumerate(among):
            if leave_out and i == j:
                continue
            ta = a[:3, 3] + gr.GRASP_CENTER_Z * a[:3, 2]
            tb = b[:3, 3] + gr.GRASP_CENTER_Z * b[:3, 2]
            ang = min(
                Rotation.from_matrix(a[:3, :3].T @ R).magnitude()
                for R in (b[:3, :3], b[:3, :3] @ flip)
            )
            d = np.linalg.norm(ta - tb) / gr.DENSITY_SIGMA_T
            ks.append(np.exp(-0.5 * d**2 - 0.5 * (np.degrees(ang) / gr.DENSITY_SIGMA_DEG) ** 2))
        out.append(np.mean(ks))
    return np.array(out)


def test_grasp_density_against_the_pairwise_reference():
    rng = np.random.default_rng(2)
    g = _random_poses(rng, 40, 0.01)
    g[20:, :3, :3] = g[:20, :3, :3] @ np.diag([-1.0, -1.0, 1.0])  # turned halves of the first
    g[20:, :3, 3] = g[:20, :3, 3] + rng.normal(0, 0.004, (20, 3))
    got = gr.grasp_density(g, chunk=7)
    np.testing.assert_allclose(got, _plain_density(g, g, True), rtol=1e-9, atol=1e-15)
    assert got.min() > 0.5 / 39  # each grasp has its turned twin near it
    other = _random_poses(rng, 9, 0.01)
    np.testing.assert_allclose(
        gr.grasp_density(other, among=g), _plain_density(other, g, False), rtol=1e-9, atol=1e-15
    )
    assert gr.grasp_density(g[:1], among=g[:1])[0] == pytest.approx(1.0)


def test_grasp_density_is_unchanged_by_a_rigid_motion_and_checks_input():
    rng = np.random.default_rng(3)
    g = _random_poses(rng, 60, 0.02)
    T = _random_poses(rng, 1, 0.5)[0]
    np.testing.assert_allclose(gr.grasp_density(T @ g), gr.grasp_density(g), rtol=1e-10)
    far = g.copy()
    far[:, :3, 3] *= 100.0  # spread over metres: nothing near anything
    assert gr.grasp_density(far).max() < 1e-30
    with pytest.raises(ValueError, match="at least 2 grasps"):
        gr.grasp_density(g[:1])
    with pytest.raises(ValueError, match="grasps must be"):
        gr.grasp_density(g[:, :3])
    with pytest.raises(ValueError, match="kernel widths"):
        gr.grasp_density(g, sigma_t=0.0)


def test_relative_density_over_the_median_and_its_reference_subset():
    rng = np.random.default_rng(4)
    g = _random_poses(rng, 50, 0.01)
    rel = gr.relative_density(g)
    np.testing.assert_allclose(rel, gr.grasp_density(g) / np.median(gr.grasp_density(g)))
    assert np.median(rel) == pytest.approx(1.0)
    # against the first 20 only: those 20 leave themselves out, the other 30 do not need to
    sub = gr.relative_density(g, reference=20)
    want = np.r_[gr.grasp_density(g[:20]), gr.grasp_density(g[20:], among=g[:20])]
    np.testing.assert_allclose(sub, want / np.median(want))
    far = g.copy()
    far[:, :3, 3] *= 100.0  # no neighbours: the median density is 0, nothing is told apart
    np.testing.assert_array_equal(gr.relative_density(far), np.ones(50))
    with pytest.raises(ValueError, match="reference must be at least 2"):
        gr.relative_density(g, reference=1)
    # a non-finite pose gets 0 and is left out of the others' estimate
    bad = g.copy()
    bad[7] = np.nan
    got = gr.relative_density(bad)
    assert got[7] == 0.0
    keep = np.arange(50) != 7
    np.testing.assert_allclose(got[keep], gr.relative_density(g[keep]))


PALM_FRONT = gr.PALM_BOX.hi[2]


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.normal(size=3)
    return T


def test_palm_gaps_against_a_hand_computation_and_move_with_the_scene():
    """One grasp at the identity: the gap is the least z - 0.066 of the points in front of
    the palm's face and in its x-y footprint (grown by the margin)."""
    front = gr.PALM_BOX.hi[2]
    pts = np.array(
        [
            [0.0, 0.0, front + 0.012],  # in front: gap 12 mm
            [0.05, 0.02, front + 0.007],  # in front, inside the footprint: 7 mm
            [0.0, 0.0316 + 0.002, front + 0.001],  # 2 mm beside the footprint
            [0.0, 0.0, front - 0.001],  # inside the palm's box: points_in_gripper's
            [0.2, 0.0, front + 0.0001],  # far beside it
        ]
    )
    eye = np.eye(4)[None]
    np.testing.assert_allclose(gr.palm_gaps(pts, eye), [0.007])
    np.testing.assert_allclose(gr.palm_gaps(pts, eye, margin=0.003), [0.001])
    assert gr.palm_gaps(pts[[4]], eye)[0] == np.inf
    with pytest.raises(ValueError, match="points must be"):
        gr.palm_gaps(pts[:, :2], eye)
    # a rigid motion of cloud and grasps changes no gap (float64); chunks change nothing
    rng = np.random.default_rng(3)
    cloud = rng.uniform(-0.05, 0.05, size=(400, 3)) * [1.0, 1.0, 0.2]  # a slab, z in +-1 cm
    grasps = np.stack([_random_pose(rng) for _ in range(60)])
    grasps[:, :3, :3] = np.diag([1.0, -1.0, -1.0])  # facing the slab from above
    lift = 0.01 + PALM_FRONT + rng.uniform(-0.005, 0.02, 60)
    grasps[:, :3, 3] = np.c_[rng.uniform(-0.02, 0.02, (60, 2)), lift]
    gaps = gr.palm_gaps(cloud, grasps, margin=0.003)
    finite = np.isfinite(gaps)
    assert finite.all() and (gaps < 0.01).any() and (gaps > 0.01).any()
    top = cloud[:, 2].max()
    assert (gaps >= lift - PALM_FRONT - top - 1e-12).all()  # nothing nearer than the top
    T = _random_pose(rng)
    moved = gr.palm_gaps(cloud @ T[:3, :3].T + T[:3, 3], T @ grasps, margin=0.003, chunk=7)
    np.testing.assert_allclose(moved, gaps, atol=1e-12)


def test_next_draw_size_is_the_shortfall_at_the_pass_rate_with_a_quarter_to_spare():
    # 30 of 100 passed, 70 short: 1.25 * 70 / 0.3 = 291.67 -> 292
    assert gr.next_draw_size(100, 30, 100) == 292
    # the rate so far counts every grasp drawn: 60 of 250 -> 1.25 * 40 / 0.24 = 208.33 -> 209
    assert gr.next_draw_size(100, 60, 250) == 209
    # at most 4 times the target; a pass rate under 5% counts as 5%
    assert gr.next_draw_size(100, 1, 100) == 400
    assert gr.next_draw_size(1000, 10, 1000) == 4000
    # nearly full: still at least one grasp
    assert gr.next_draw_size(100, 99, 100) == 2
    assert gr.next_draw_size(10, 0, 0) == 40
