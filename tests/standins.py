"""Generated stand-ins for the real-data fixtures (``../shared/fixtures``, see ``conftest``).

A clone without the fixtures still runs the code paths the fixture tests cover, on files
made here in the fixtures' formats:

- :func:`write_acronym_mug`: a procedural mug as an ACRONYM sample: a raw-unit OBJ under
  ``meshes/Mug/`` (``object/scale`` != 1, not centred) and ``grasps/Mug_<id>_<scale>.h5``
  with labelled grasps, written by :func:`equigrasp.data.acronym.write_acronym`;
- :func:`write_gripper_files`: ``franka_gripper_collision_mesh.stl`` (hand and two open
  fingers as three separate closed bodies with the real mesh's bounds) and
  ``panda_control_points.npy`` (6-DOF GraspNet's ``(20, 4)`` float32 layout);
- :func:`write_realsense_capture`: a depth-camera capture of a procedural mug on a table,
  ray cast through a RealSense-like pinhole camera, saved like ``realsense/*.npy``: a
  NumPy 1.x protocol-2 pickle of a dict (it names ``numpy.core``, as the real files do).
"""

from __future__ import annotations

import io
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from equigrasp.data.acronym import write_acronym
from equigrasp.data.objects import make_object
from equigrasp.data.synthetic import GRASP_DEPTH, antipodal_grasps

__all__ = [
    "GRIPPER_BODY_BOUNDS",
    "REALSENSE_INTRINSICS",
    "AcronymStandin",
    "grasp_centres",
    "write_acronym_mug",
    "write_gripper_files",
    "write_realsense_capture",
]


@dataclass
class AcronymStandin:
    """What :func:`write_acronym_mug` wrote.

    Attributes:
        root: the folder holding ``grasps/`` and ``meshes/`` (ACRONYM's layout).
        h5: the grasp file.
        mesh_file: ``object/file``, relative to ``root``.
        scale: ``object/scale`` (raw mesh units -> metres).
        mesh: the object in metres, in the grasps' frame (what a reader should get back).
        transforms: ``(G, 4, 4)`` float64, every grasp written.
        success: ``(G,)`` bool, their labels.
    """

    root: Path
    h5: Path
    mesh_file: str
    scale: float
    mesh: trimesh.Trimesh
    transforms: np.ndarray
    success: np.ndarray


def write_acronym_mug(
    root: str | Path,
    seed: int = 0,
    n_success: int = 130,
    n_fail: int = 70,
    scale: float = 0.0004,
    offset: tuple[float, float, float] = (0.012, -0.021, 0.047),
) -> AcronymStandin:
    """Write procedural mug ``seed`` as an ACRONYM sample under ``root``.

    The mesh (metres) is moved by ``offset`` (so, like ACRONYM's, it is not centred) and
    stored in raw units (divided by ``scale``) as ``meshes/Mug/standin<seed>.obj``. The
    grasps are ``n_success`` collision-free antipodal grasps (label 1) followed, interleaved
    every third row, by ``n_fail`` copies of them pulled 0.3 m back along their approach
    axis (label 0: nothing between the fingers). The file name carries the scale, as
    ACRONYM's do: ``grasps/Mug_standin<seed>_<scale>.h5``.
    """
    root = Path(root)
    mesh = make_object("mug", seed).mesh.copy()
    mesh.apply_translation(offset)
    ok_grasps = antipodal_grasps(mesh, n_success, rng=seed)
    if len(ok_grasps) != n_success:
        raise ValueError(f"mug {seed}: only {len(ok_grasps)} antipodal grasps")
    bad = ok_grasps[np.arange(n_fail) % n_success].copy()
    bad[:, :3, 3] -= 0.3 * bad[:, :3, 2]
    n = n_success + n_fail
    success = np.ones(n, dtype=bool)
    fail_rows = (np.arange(n_fail) * 3 + 1) if 3 * n_fail <= n else np.arange(n_fail)
    success[fail_rows] = False
    transforms = np.empty((n, 4, 4))
    transforms[success], transforms[~success] = ok_grasps, bad
    mesh_file = f"meshes/Mug/standin{seed:04d}.obj"
    raw = mesh.copy()
    raw.apply_scale(1.0 / scale)
    (root / "meshes" / "Mug").mkdir(parents=True, exist_ok=True)
    raw.export(root / mesh_file)
    h5 = write_acronym(
        root / "grasps" / f"Mug_standin{seed:04d}_{scale!r}.h5",
        transforms,
        success,
        mesh_file,
        scale,
        mesh_root=root,
    )
    return AcronymStandin(root, h5, mesh_file, scale, mesh, transforms, success)


def grasp_centres(transforms: np.ndarray) -> np.ndarray:
    """The point between the pads, ``(0, 0, GRASP_DEPTH)`` of each grasp frame: ``(G, 3)``."""
    return (np.asarray(transforms) @ np.array([0.0, 0.0, GRASP_DEPTH, 1.0]))[:, :3]


#: ``(lo, hi)`` of the real collision mesh's three bodies (+x finger, -x finger, hand),
#: measured on NVlabs/acronym's ``franka_gripper_collision_mesh.stl`` (metres, 0.01 mm).
GRIPPER_BODY_BOUNDS: tuple[tuple[tuple[float, ...], tuple[float, ...]], ...] = (
    ((0.03987, -0.01049, 0.05853), (0.0664, 0.01048, 0.11225)),
    ((-0.0664, -0.01048, 0.05853), (-0.03987, 0.01049, 0.11225)),
    ((-0.10043, -0.03164, -0.02592), (0.10399, 0.03162, 0.06596)),
)

# 6-DOF GraspNet's panda control points: ten (+x, -x) pairs from the pad base to the tip.
_CP_X, _CP_Y, _CP_Z0, _CP_DZ = 0.052687433, 5.9955313e-05, 0.075273141, 0.03 / 9


def write_gripper_files(folder: str | Path) -> tuple[Path, Path]:
    """Write ``franka_gripper_collision_mesh.stl`` and ``panda_control_points.npy`` into
    ``folder`` (the fixture's ``gripper/`` layout); returns their paths.

    The STL holds three separate boxes with :data:`GRIPPER_BODY_BOUNDS` (the real bodies'
    bounds; the real finger bodies are not boxes); the ``.npy`` is ``(20, 4)`` float32
    homogeneous points: rows ``2k, 2k + 1`` are ``(+x, -y, z_k)`` and ``(-x, +y, z_k)``
    with ``z_k`` from the pad base (0.0753) to the tip (0.1053).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    boxes = []
    for lo, hi in GRIPPER_BODY_BOUNDS:
        lo_a, hi_a = np.asarray(lo), np.asarray(hi)
        tf = trimesh.transformations.translation_matrix((lo_a + hi_a) / 2)
        boxes.append(trimesh.creation.box(extents=hi_a - lo_a, transform=tf))
    stl = folder / "franka_gripper_collision_mesh.stl"
    trimesh.util.concatenate(boxes).export(stl)
    k = np.repeat(np.arange(10), 2)
    sign = np.tile([1.0, -1.0], 10)
    cp = np.stack([sign * _CP_X, -sign * _CP_Y, _CP_Z0 + k * _CP_DZ, np.ones(20)], axis=1).astype(
        np.float32
    )
    npy = folder / "panda_control_points.npy"
    np.save(npy, cp)
    return stl, npy


#: Pinhole intrinsics of the stand-in capture (those of the RealSense fixtures, rounded).
REALSENSE_INTRINSICS = np.array([[616.4, 0.0, 310.3], [0.0, 616.2, 236.6], [0.0, 0.0, 1.0]])


def _camera(view: np.ndarray, target: np.ndarray, distance: float) -> tuple[np.ndarray, ...]:
    """Camera centre ``(3,)`` and rotation ``(3, 3)`` (columns: image right, image down,
    optical axis, in the world frame) looking at ``target`` from ``distance`` along
    ``view``, with world ``+z`` up in the image."""
    view = view / np.linalg.norm(view)
    centre = target + distance * view
    forward = -view
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return centre, np.stack([right, down, forward], axis=1)


def write_realsense_capture(
    path: str | Path,
    seed: int = 5,
    view: tuple[float, float, float] = (0.3, -0.8, 0.52),
    distance: float = 0.47,
    noise: float = 0.0005,
    extra: dict[str, object] | None = None,
) -> Path:
    """Write a RealSense-like capture of procedural mug ``seed`` standing on a table.

    A 480 x 640 pinhole camera (:data:`REALSENSE_INTRINSICS`) ``distance`` metres from the
    mug's centre along ``view`` casts one ray per pixel: ``depth`` (480, 640) float32 is the
    optical-axis depth of the first hit on the mug or on the table plane ``z = 0`` (NaN where
    a ray meets neither within 1 m), with ``noise`` metres of Gaussian depth noise on the
    mug; ``smoothed_object_pc`` (M, 3) float64 is the mug's pixels back-projected (camera
    frame, metres: +z along the optical axis, the mug about ``distance`` away);
    ``image`` (480, 640, 3) uint8 a shaded picture; ``intrinsics_matrix`` (3, 3) float64;
    ``base_to_camera_rt`` the placeholder string of the real files. ``extra`` entries are
    added to the dict.

    The file is what ``np.load(path, allow_pickle=True, encoding="latin1").item()`` reads:
    a protocol-2 pickle naming ``numpy.core``, like the real NumPy 1.x captures.
    """
    rng = np.random.default_rng(seed)
    mesh = make_object("mug", seed).mesh
    lo, hi = mesh.bounds
    centre, R = _camera(np.asarray(view, dtype=np.float64), (lo + hi) / 2, distance)
    K = REALSENSE_INTRINSICS
    h, w = 480, 640
    v, u = np.mgrid[0:h, 0:w]
    pix = np.stack([u.ravel() + 0.5, v.ravel() + 0.5, np.ones(h * w)], axis=1)
    rays_cam = pix @ np.linalg.inv(K).T  # z = 1: depth along the optical axis
    rays = rays_cam @ R.T  # world directions, (h w, 3)
    depth = np.full(h * w, np.nan)
    # the table plane z = 0 (below the camera)
    t_table = -centre[2] / rays[:, 2]
    on_table = (t_table > 0) & (t_table < 1.0)
    depth[on_table] = t_table[on_table]
    # the mug: rays inside its projected bounding box only
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    cam_c = (corners - centre) @ R
    uv = cam_c[:, :2] / cam_c[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    box = (
        (pix[:, 0] >= uv[:, 0].min() - 1)
        & (pix[:, 0] <= uv[:, 0].max() + 1)
        & (pix[:, 1] >= uv[:, 1].min() - 1)
        & (pix[:, 1] <= uv[:, 1].max() + 1)
    )
    idx = np.flatnonzero(box)
    unit = rays[idx] / np.linalg.norm(rays[idx], axis=1, keepdims=True)
    locs, ray_i, tri = mesh.ray.intersects_location(
        np.repeat(centre[None], len(idx), 0), unit, multiple_hits=False
    )
    hit = idx[ray_i]
    z = (locs - centre) @ R[:, 2] + rng.normal(0.0, noise, len(hit))
    depth[hit] = z
    on_mug = np.zeros(h * w, dtype=bool)
    on_mug[hit] = True
    points = (rays_cam[on_mug] * depth[on_mug, None]).astype(np.float64)
    image = np.zeros((h * w, 3), dtype=np.uint8)
    image[on_table] = (150, 130, 110)
    shade = np.abs(np.einsum("ij,ij->i", mesh.face_normals[tri], unit[ray_i]))
    image[hit] = (np.array([40.0, 70.0, 200.0]) * (0.3 + 0.7 * shade[:, None])).astype(np.uint8)
    capture = {
        "smoothed_object_pc": points,
        "depth": depth.reshape(h, w).astype(np.float32),
        "image": image.reshape(h, w, 3),
        "intrinsics_matrix": K.copy(),
        "base_to_camera_rt": "base_to_camera_rt",  # the real files' placeholder string
        **(extra or {}),
    }
    blob = pickle.dumps(np.array(capture, dtype=object), protocol=2)
    blob = blob.replace(b"cnumpy._core.multiarray\n", b"cnumpy.core._multiarray_umath\n")
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "|O", "fortran_order": False, "shape": ()})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(buf.getvalue() + blob)
    return path
