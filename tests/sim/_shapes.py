"""Small convex test shapes and grasp builders shared by the simulator tests."""

from __future__ import annotations

import numpy as np
import trimesh

TOP_DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


def box_parts(extents: tuple[float, float, float] = (0.04, 0.04, 0.1)) -> list[np.ndarray]:
    """One box part centred at the origin."""
    return [np.asarray(trimesh.creation.box(extents=extents).vertices)]


def lying_cylinder(radius: float = 0.02, length: float = 0.1) -> list[np.ndarray]:
    """A cylinder along y (round in the x-z plane), centred at the origin."""
    c = trimesh.creation.cylinder(radius=radius, height=length, sections=32)
    c.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    return [np.asarray(c.vertices)]


def top_down_grasp(tip_z: float, x: float = 0.0, y: float = 0.0) -> np.ndarray:
    """Gripper pointing down (-z), closing along x, fingertips at height ``tip_z``."""
    T = np.eye(4)
    T[:3, :3] = TOP_DOWN
    T[:3, 3] = np.array([x, y, tip_z]) - TOP_DOWN @ np.array([0.0, 0.0, 0.1122])
    return T


def random_se3(rng: np.random.Generator, scale: float = 0.5) -> np.ndarray:
    """A random rigid transform (uniform rotation, translation in a cube)."""
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.uniform(-scale, scale, 3)
    return T


def perturb(
    grasps: np.ndarray, dist: float, angle_deg: float, rng: np.random.Generator
) -> np.ndarray:
    """Move each grasp by ``dist`` in a random direction and rotate it by ``angle_deg`` about
    a random axis through the grasp centre."""
    from scipy.spatial.transform import Rotation

    out = grasps.copy()
    n = len(grasps)
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    dR = Rotation.from_rotvec(axes * np.deg2rad(angle_deg)).as_matrix()
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    c_local = np.array([0.0, 0.0, 0.1034])
    centre = np.einsum("gij,j->gi", grasps[:, :3, :3], c_local) + grasps[:, :3, 3]
    R_new = dR @ grasps[:, :3, :3]
    centre_new = centre + dist * dirs
    out[:, :3, :3] = R_new
    out[:, :3, 3] = centre_new - np.einsum("gij,j->gi", R_new, c_local)
    return out
