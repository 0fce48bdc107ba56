"""Franka Panda parallel-jaw gripper in the ACRONYM grasp frame.

Frame convention (ACRONYM's): +z is the approach direction, x is the
finger closing direction, the origin is at the hand base. All numbers are metres and are
the Panda hand's (the real collision mesh is only used by the tests to check them):

- palm box: x in [-0.1004, 0.1040], y in [-0.0316, 0.0316], z in [-0.0259, 0.066];
- fingers (fully open): x in +-[0.0399, 0.0664], y in [-0.0105, 0.0105], z in [0.0585, 0.1122];
- maximum opening 0.08 m (0.04 m per finger); grasp centre between the pads at z ~ 0.1034.

The same geometry is offered as

- :func:`collision_boxes`: oriented boxes for fast numpy checks (:func:`points_in_gripper`);
- :func:`control_points`: 6-DOF GraspNet's control points (loss / distance metric);
- :func:`gripper_marker`: a small trimesh marker for pictures;
- :func:`gripper_mesh`: the box hand as a mesh (used to compare with the real collision mesh);
- :mod:`equigrasp.sim.mujoco_sim` builds its MuJoCo bodies from :data:`PALM_BOX` and
  :data:`FINGER_BOX`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

__all__ = [
    "FINGER_BOX",
    "FINGER_CLOSED_LIMIT",
    "FINGER_TRAVEL",
    "GRASP_CENTER_Z",
    "MAX_OPENING",
    "PALM_BOX",
    "Box",
    "collision_boxes",
    "control_points",
    "gripper_marker",
    "gripper_mesh",
    "points_in_gripper",
]


@dataclass(frozen=True)
class Box:
    """Axis-aligned box in the gripper frame, given by its corners ``lo`` and ``hi`` (3,)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    @property
    def center(self) -> np.ndarray:
        """Box centre, (3,)."""
        return (np.asarray(self.lo) + np.asarray(self.hi)) / 2.0

    @property
    def half_size(self) -> np.ndarray:
        """Half extents, (3,)."""
        return (np.asarray(self.hi) - np.asarray(self.lo)) / 2.0

    def shifted_x(self, dx: float) -> Box:
        """The same box translated by ``dx`` along x."""
        return Box(
            (self.lo[0] + dx, self.lo[1], self.lo[2]), (self.hi[0] + dx, self.hi[1], self.hi[2])
        )

    def mirrored_x(self) -> Box:
        """The box mirrored through the plane x = 0."""
        return Box((-self.hi[0], self.lo[1], self.lo[2]), (-self.lo[0], self.hi[1], self.hi[2]))

    def inflated(self, margin: float) -> Box:
        """The box grown by ``margin`` on every side (shrunk when negative)."""
        m = float(margin)
        return Box(
            (self.lo[0] - m, self.lo[1] - m, self.lo[2] - m),
            (self.hi[0] + m, self.hi[1] + m, self.hi[2] + m),
        )


#: Hand (palm) box.
PALM_BOX = Box((-0.1004, -0.0316, -0.0259), (0.1040, 0.0316, 0.066))
#: The +x finger at full opening; the -x finger is its mirror image.
FINGER_BOX = Box((0.0399, -0.0105, 0.0585), (0.0664, 0.0105, 0.1122))
#: Maximum distance between the finger pads (m).
MAX_OPENING = 0.08
#: Travel of each finger from fully open to closed (m); the simulator's joint range.
FINGER_TRAVEL = 0.04
#: Joint value at which the two pads would touch (inner face x = 0.0399 - q = 0).
FINGER_CLOSED_LIMIT = FINGER_BOX.lo[0]
#: Depth (z) of the grasp centre between the pads.
GRASP_CENTER_Z = 0.1034


def finger_boxes(opening: float | None = None) -> tuple[Box, Box]:
    """The (+x, -x) finger boxes for a pad-to-pad ``opening`` in [0, 0.08] m (default: the
    open pose, pads 0.0798 m apart)."""
    if opening is None:
        return FINGER_BOX, FINGER_BOX.mirrored_x()
    if not 0.0 <= opening <= MAX_OPENING + 1e-9:
        raise ValueError(f"opening must be in [0, {MAX_OPENING}], got {opening}")
    dx = (opening - 2.0 * FINGER_BOX.lo[0]) / 2.0
    right = FINGER_BOX.shifted_x(dx)
    return right, right.mirrored_x()


def collision_boxes(opening: float | None = None, margin: float = 0.0) -> list[Box]:
    """Palm, +x finger and -x finger boxes, each grown by ``margin`` (m)."""
    right, left = finger_boxes(opening)
    return [b.inflated(margin) for b in (PALM_BOX, right, left)]


def points_in_gripper(
    points: np.ndarray,
    grasps: np.ndarray,
    margin: float = 0.0,
    opening: float | None = None,
    chunk: int = 64,
) -> np.ndarray:
    """Count object points inside the gripper's collision boxes for each grasp.

    Args:
        points: (N, 3) points in the object/world frame (e.g. dense surface samples).
        grasps: (G, 4, 4) gripper poses in the same frame.
        margin: boxes are grown by this much (m) before the test.
        opening: finger opening (m); default the open pose.
        chunk: grasps processed at once (memory ~ chunk * N * 3 floats).

    Returns:
        (G,) int64 number of points inside any box (0 means collision-free at this sampling).
    """
    pts = np.asarray(points, dtype=np.float64)
    T = np.asarray(grasps, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {pts.shape}")
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"grasps must be (G, 4, 4), got {T.shape}")
    boxes = collision_boxes(opening, margin)
    centres = np.stack([b.center for b in boxes])  # (B, 3)
    halves = np.stack([b.half_size for b in boxes])  # (B, 3)
    y_lo = float((centres[:, 1] - halves[:, 1]).min())
    y_hi = float((centres[:, 1] + halves[:, 1]).max())
    y_mid, y_half = 0.5 * (y_lo + y_hi), 0.5 * (y_hi - y_lo)
    out = np.zeros(len(T), dtype=np.int64)
    for s in range(0, len(T), chunk):
        R = T[s : s + chunk, :3, :3]
        t = T[s : s + chunk, :3, 3]
        C = len(R)
        # local = R^T (p - t) = p R - t R for all C grasps with one GEMM: (N, C, 3)
        local = (pts @ R.transpose(1, 0, 2).reshape(3, 3 * C)).reshape(-1, C, 3)
        local -= np.einsum("cj,cji->ci", t, R)
        # Every box lies in the slab |y - y0| <= y_half: test the rest only for points there.
        n_i, c_i = np.nonzero(np.abs(local[..., 1] - y_mid) <= y_half)
        sub = local[n_i, c_i]  # (K, 3)
        inside = np.zeros(len(sub), dtype=bool)
        for c, h in zip(centres, halves, strict=True):
            inside |= (np.abs(sub - c) <= h).all(axis=-1)
        out[s : s + chunk] = np.bincount(c_i[inside], minlength=C)
    return out


def control_points(symmetric: bool = False) -> np.ndarray:
    """6-DOF GraspNet's gripper control points in the gripper frame.

    GraspNet uses six points: the origin twice, the two finger-pad bases and the two
    fingertips, at the coordinates of its ``panda.npy`` (x 0.5 mm inside the centre of our
    open finger boxes, y a few hundredths of a millimetre off the closing plane). With
    ``symmetric`` the finger points are rotated by pi about z (x and y signs swapped): the
    same gripper, which GraspNet's loss uses to handle the gripper's symmetry.

    Returns:
        (6, 3) float64 points.
    """
    x, y = 0.052687433, -5.9955313e-05  # panda.npy's first finger point (the other: -x, -y)
    z_base, z_tip = 0.075273141, 0.10527314
    s = -1.0 if symmetric else 1.0
    return np.array(
        [
            [0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0],
            [s * x, s * y, z_base],
            [-s * x, -s * y, z_base],
            [s * x, s * y, z_tip],
            [-s * x, -s * y, z_tip],
        ]
    )


def _box_mesh(box: Box) -> trimesh.Trimesh:
    return trimesh.creation.box(
        extents=box.half_size * 2.0,
        transform=trimesh.transformations.translation_matrix(box.center),
    )


def gripper_mesh(opening: float | None = None) -> trimesh.Trimesh:
    """The box-model hand (palm + both fingers) as one mesh in the gripper frame."""
    return trimesh.util.concatenate([_box_mesh(b) for b in collision_boxes(opening)])


def gripper_marker(
    radius: float = 0.002, color: tuple[int, int, int, int] = (0, 160, 230, 255)
) -> trimesh.Trimesh:
    """A small "fork" marker (stem + bar + two fingers) of thin cylinders for pictures.

    Built from the five distinct control points: stem origin -> (0, 0, 0.0659), bar between
    the finger bases, two fingers to the tips (the usual ACRONYM / GraspNet drawing).
    """
    x = (FINGER_BOX.lo[0] + FINGER_BOX.hi[0]) / 2.0
    z_palm = PALM_BOX.hi[2]
    z_tip = FINGER_BOX.hi[2]
    segs = [
        ((0.0, 0.0, 0.0), (0.0, 0.0, z_palm)),
        ((-x, 0.0, z_palm), (x, 0.0, z_palm)),
        ((x, 0.0, z_palm), (x, 0.0, z_tip)),
        ((-x, 0.0, z_palm), (-x, 0.0, z_tip)),
    ]
    parts = [
        trimesh.creation.cylinder(radius=radius, segment=np.array(s), sections=8) for s in segs
    ]
    marker = trimesh.util.concatenate(parts)
    marker.visual.face_colors = np.tile(np.array(color, dtype=np.uint8), (len(marker.faces), 1))
    return marker


#: Rubber pad of the real Panda finger (the +x one), from sections of the real collision
#: mesh: the inner face is at x = 0.0399 only over the last ~1.8 cm (z >= 0.094) and is
#: ~1.8 cm wide there; towards the palm the face recedes (x = 0.0424 at z = 0.06).
PAD_BOX = Box((0.0399, -0.009, 0.0942), (0.0664, 0.009, 0.1122))
#: How far the finger's inner face recedes above the pad (m), real mesh ~0.0025.
FINGER_RECESS = 0.0015


def finger_parts(pad: Box = PAD_BOX, recess: float = FINGER_RECESS) -> tuple[Box, Box]:
    """The +x finger as (pad, body): the pad box at the fingertip and the rest of the finger
    (z from the finger base to the pad) with its inner face receded by ``recess``."""
    body = Box(
        (FINGER_BOX.lo[0] + recess, FINGER_BOX.lo[1], FINGER_BOX.lo[2]),
        (FINGER_BOX.hi[0], FINGER_BOX.hi[1], pad.lo[2]),
    )
    return pad, body
