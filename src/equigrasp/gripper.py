"""Franka Panda parallel-jaw gripper in the ACRONYM grasp frame.

Frame convention (ACRONYM's): +z is the approach direction, x is the
finger closing direction, the origin is at the hand base. All numbers are metres and are
the Panda hand's (the real collision mesh is only used by the tests to check them):

- palm box: x in [-0.1004, 0.1040], y in [-0.0316, 0.0316], z in [-0.0259, 0.066];
- fingers (fully open): x in +-[0.0399, 0.0664], y in [-0.0105, 0.0105], z in [0.0585, 0.1122];
- maximum opening 0.08 m (0.04 m per finger); grasp centre between the pads at z ~ 0.1034.

The same geometry is offered as

- :func:`collision_boxes`: oriented boxes for fast numpy checks (:func:`points_in_gripper`,
  :func:`palm_gaps` for the room in front of the palm, and
  :func:`hidden_hand_share` for one camera's view);
- :func:`control_points`: 6-DOF GraspNet's control points (loss / distance metric);
- :func:`gripper_marker`: a small trimesh marker for pictures;
- :func:`grasp_density` / :func:`relative_density`: how many of a set's other grasps hold the
  object about the same way;
- :func:`gripper_mesh`: the box hand as a mesh (used to compare with the real collision mesh);
- :mod:`equigrasp.sim.mujoco_sim` builds its MuJoCo bodies from :data:`PALM_BOX` and
  :data:`FINGER_BOX`.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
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
    "grasp_density",
    "gripper_marker",
    "gripper_mesh",
    "hidden_hand_share",
    "next_draw_size",
    "palm_gaps",
    "points_in_gripper",
    "relative_density",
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


def _hand_frames(
    points: np.ndarray, grasps: np.ndarray, chunk: int
) -> Iterator[tuple[int, np.ndarray]]:
    """``(start, local)`` for each run of ``chunk`` grasps: ``local (N, C, 3)`` are
    ``points (N, 3)`` in the frames of ``grasps[start : start + C]`` (checked first)."""
    pts = np.asarray(points, dtype=np.float64)
    T = np.asarray(grasps, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {pts.shape}")
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"grasps must be (G, 4, 4), got {T.shape}")
    for s in range(0, len(T), chunk):
        R = T[s : s + chunk, :3, :3]
        t = T[s : s + chunk, :3, 3]
        C = len(R)
        # local = R^T (p - t) = p R - t R for all C grasps with one GEMM: (N, C, 3)
        local = (pts @ R.transpose(1, 0, 2).reshape(3, 3 * C)).reshape(-1, C, 3)
        local -= np.einsum("cj,cji->ci", t, R)
        yield s, local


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
    boxes = collision_boxes(opening, margin)
    centres = np.stack([b.center for b in boxes])  # (B, 3)
    halves = np.stack([b.half_size for b in boxes])  # (B, 3)
    y_lo = float((centres[:, 1] - halves[:, 1]).min())
    y_hi = float((centres[:, 1] + halves[:, 1]).max())
    y_mid, y_half = 0.5 * (y_lo + y_hi), 0.5 * (y_hi - y_lo)
    out = np.zeros(len(grasps), dtype=np.int64)
    for s, local in _hand_frames(points, grasps, chunk):
        C = local.shape[1]
        # Every box lies in the slab |y - y0| <= y_half: test the rest only for points there.
        n_i, c_i = np.nonzero(np.abs(local[..., 1] - y_mid) <= y_half)
        sub = local[n_i, c_i]  # (K, 3)
        inside = np.zeros(len(sub), dtype=bool)
        for c, h in zip(centres, halves, strict=True):
            inside |= (np.abs(sub - c) <= h).all(axis=-1)
        out[s : s + C] = np.bincount(c_i[inside], minlength=C)
    return out


def palm_gaps(
    points: np.ndarray, grasps: np.ndarray, margin: float = 0.0, chunk: int = 64
) -> np.ndarray:
    """How far each hand's palm is from the object in front of it, along the approach axis.

    For each grasp, the least ``z - PALM_BOX.hi[2]`` (gripper frame) over the points in
    front of the palm's face (``z >= PALM_BOX.hi[2]``) and in its x-y footprint grown by
    ``margin``. A point behind the face is in the palm's box, which
    :func:`points_in_gripper` counts. The gaps are unchanged by a rigid motion of points
    and grasps together.

    Args:
        points: ``(N, 3)`` cloud points, in the grasps' frame.
        grasps: ``(G, 4, 4)`` gripper poses.
        margin: the footprint grown by this much (m) in x and y.
        chunk: grasps processed at once.

    Returns:
        ``(G,)`` float64 gaps (m, >= 0); ``inf`` where no point is in front of the palm.
    """
    c, h = PALM_BOX.center, PALM_BOX.half_size
    front = float(PALM_BOX.hi[2])
    out = np.full(len(grasps), np.inf)
    for s, local in _hand_frames(points, grasps, chunk):
        C = local.shape[1]
        gap = local[..., 2] - front  # (N, C)
        inside = (
            (np.abs(local[..., 0] - c[0]) <= h[0] + margin)
            & (np.abs(local[..., 1] - c[1]) <= h[1] + margin)
            & (gap >= 0.0)
        )
        out[s : s + C] = np.where(inside, gap, np.inf).min(axis=0)
    return out


#: Grid points per axis in each collision box for :func:`hidden_hand_share`.
HIDDEN_GRID = 5
#: How far behind the seen surface (m, along the camera ray) a point counts as hidden.
HIDDEN_SLACK = 0.005
#: The image disc (in median spacings of the seen points) searched for a seen point in
#: front. A randomly sampled cloud leaves holes wider than its median spacing: for points
#: spread evenly in the image, a disc of 1.5 spacings holds none about a fifth of the
#: time, one of 3 spacings about once in 500.
HIDDEN_RADIUS = 3.0


def _box_grid(per_axis: int = HIDDEN_GRID) -> np.ndarray:
    """``per_axis**3`` cell centres in each open collision box, palm then fingers:
    ``(3 per_axis**3, 3)`` in the gripper frame (each box holds a third of them)."""
    cells = (np.arange(per_axis) + 0.5) / per_axis
    out = []
    for b in collision_boxes():
        lo, hi = np.asarray(b.lo), np.asarray(b.hi)
        axes = [lo[k] + cells * (hi[k] - lo[k]) for k in range(3)]
        out.append(np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3))
    return np.concatenate(out)


def hidden_hand_share(
    points: np.ndarray,
    camera: np.ndarray,
    grasps: np.ndarray,
    slack: float = HIDDEN_SLACK,
) -> np.ndarray:
    """The share of each open hand that lies behind the surface a camera saw.

    ``points`` are what one camera at ``camera`` saw of the object. A point of space lies
    *behind the seen surface* when a seen point on (about) the same camera ray (within
    ``HIDDEN_RADIUS`` median point spacings of it in the image) is nearer the camera by more
    than ``slack``: there the object may go on unseen. Space in front of the seen surface,
    or on rays that miss the object, the camera saw empty (the disc widens the seen
    outline by up to ``HIDDEN_RADIUS`` median spacings). The hand is a grid of
    ``HIDDEN_GRID**3`` cells in each of its three collision boxes (palm and open fingers,
    so each box weighs a third), moved by each grasp.

    Args:
        points: ``(N, 3)`` the seen points (metres), at least 2.
        camera: ``(3,)`` the camera's position in the same frame (the origin for a cloud
            in camera coordinates).
        grasps: ``(G, 4, 4)`` gripper poses in the same frame.
        slack: depth tolerance (m).

    Returns:
        ``(G,)`` float64 shares in [0, 1].
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    cam = np.asarray(camera, dtype=np.float64).reshape(-1)
    T = np.asarray(grasps, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
        raise ValueError(f"points must be (N, 3) with N >= 2, got {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError("points: not all finite")
    if cam.shape != (3,) or not np.isfinite(cam).all():
        raise ValueError(f"camera must be 3 finite numbers, got {camera!r}")
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"grasps must be (G, 4, 4), got {T.shape}")
    rel = pts - cam
    depth = np.linalg.norm(rel, axis=1)
    if depth.min() <= 0.0:
        raise ValueError("camera: a seen point lies at the camera position")
    axis = (rel / depth[:, None]).mean(0)
    if np.linalg.norm(axis) < 0.1:
        raise ValueError("camera: the points surround it; it did not see them from outside")
    axis /= np.linalg.norm(axis)
    e1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    z = rel @ axis
    if z.min() <= 0.0:
        raise ValueError("camera: some points lie behind it (more than 90 degrees off its axis)")
    uv = np.stack([rel @ e1, rel @ e2], 1) / z[:, None]
    tree = cKDTree(uv)
    spacing = float(np.median(tree.query(uv, k=2)[0][:, 1]))
    if spacing <= 0.0:
        raise ValueError("points: most of them repeat others (the median spacing is 0)")
    radius = HIDDEN_RADIUS * spacing

    grid = _box_grid()
    q = (np.einsum("gij,pj->gpi", T[:, :3, :3], grid) + T[:, None, :3, 3]).reshape(-1, 3) - cam
    qz = q @ axis
    ahead = qz > 1e-9  # cells behind the camera's image plane are not behind the surface
    quv = np.stack([q @ e1, q @ e2], 1)[ahead] / qz[ahead, None]
    k = min(16, len(pts))
    dist, idx = tree.query(quv, k=k, distance_upper_bound=radius)
    dist, idx = dist.reshape(len(quv), k), idx.reshape(len(quv), k)
    near = np.where(np.isfinite(dist), depth[np.minimum(idx, len(pts) - 1)], np.inf).min(1)
    hidden = np.zeros(len(q), dtype=bool)
    hidden[ahead] = near < np.linalg.norm(q[ahead], axis=1) - float(slack)
    return hidden.reshape(len(T), len(grid)).mean(1)


#: Kernel widths of :func:`grasp_density`: the pads' centre (m) and the hand's rotation (deg).
DENSITY_SIGMA_T = 0.01
DENSITY_SIGMA_DEG = 15.0


def grasp_density(
    grasps: np.ndarray,
    among: np.ndarray | None = None,
    sigma_t: float = DENSITY_SIGMA_T,
    sigma_deg: float = DENSITY_SIGMA_DEG,
    chunk: int = 512,
) -> np.ndarray:
    """A Gaussian kernel density of each grasp among the grasps of a set.

    The kernel between two grasps is ``exp(-(d / sigma_t)^2 / 2 - (a / sigma_deg)^2 / 2)``
    with ``d`` the distance between the points between their pads and ``a`` the angle of
    the rotation from one hand to the other, or to the other turned by 180 degrees about
    its approach axis (the same grasp of the symmetric hand), whichever is smaller. Both
    are unchanged by a rigid motion of the whole set, so the density is too.

    Args:
        grasps: ``(G, 4, 4)`` poses whose density is wanted.
        among: ``(M, 4, 4)`` the set it is estimated from; ``None``: ``grasps`` itself,
            each grasp leaving itself out (``G >= 2``). A grasp of ``among`` equal to one of
            ``grasps`` counts when ``among`` is given.
        sigma_t, sigma_deg: kernel widths (m, degrees).
        chunk: rows of the ``(G, M)`` kernel computed at once.

    Returns:
        ``(G,)`` float64 mean kernel values in [0, 1].
    """
    T = np.asarray(grasps, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"grasps must be (G, 4, 4), got {T.shape}")
    A = T if among is None else np.asarray(among, dtype=np.float64)
    if A.ndim != 3 or A.shape[1:] != (4, 4):
        raise ValueError(f"among must be (M, 4, 4), got {A.shape}")
    leave_out = among is None
    if len(A) - leave_out < 1:
        raise ValueError(f"a density needs at least {1 + leave_out} grasps, got {len(A)}")
    if not (sigma_t > 0 and sigma_deg > 0):
        raise ValueError(f"kernel widths must be positive, got {sigma_t}, {sigma_deg}")

    def tcp(P: np.ndarray) -> np.ndarray:
        return P[:, :3, 3] + GRASP_CENTER_Z * P[:, :3, 2]

    ta, tb = tcp(T), tcp(A)
    Ra, Rb = T[:, :3, :3], A[:, :3, :3]
    sig_rad = np.radians(sigma_deg)
    out = np.empty(len(T))
    for s in range(0, len(T), chunk):
        d2 = ((ta[s : s + chunk, None] - tb[None]) ** 2).sum(-1)
        diag = np.einsum("aji,bji->abi", Ra[s : s + chunk], Rb)  # (C, M, 3): diag of Ra^T Rb
        # trace of Ra^T Rb, and of Ra^T Rb diag(-1, -1, 1) (turned about the approach axis)
        tr = np.maximum(diag.sum(-1), diag[..., 2] - diag[..., 0] - diag[..., 1])
        angle = np.arccos(np.clip(0.5 * (tr - 1.0), -1.0, 1.0))
        k = np.exp(-0.5 * (d2 / sigma_t**2 + (angle / sig_rad) ** 2))
        if leave_out:
            k[np.arange(len(k)), np.arange(s, s + len(k))] = 0.0
        out[s : s + chunk] = k.sum(1) / (len(A) - leave_out)
    return out


#: :func:`relative_density` estimates densities against at most this many grasps of a set.
DENSITY_REFERENCE = 2000


def next_draw_size(target: int, passed: int, drawn: int) -> int:
    """Grasps to draw next when ``passed`` of the ``drawn`` so far pass a filter and
    ``target`` must: the shortfall at the pass rate so far (at least 5%), with a quarter to
    spare, at most ``4 * target`` (``GraspGenerator.predict``'s later draws)."""
    rate = max(passed / max(drawn, 1), 0.05)
    return max(1, min(4 * target, math.ceil(1.25 * (target - passed) / rate)))


def relative_density(grasps: np.ndarray, reference: int = DENSITY_REFERENCE) -> np.ndarray:
    """Each grasp's :func:`grasp_density` among the set (itself left out) over the set's
    median density: below 1 for the sparser half. The densities are taken against the first
    ``reference`` grasps of the set (a sampler's draws are in no order of their own), which
    bounds the cost for large sets.

    Args:
        grasps: ``(G, 4, 4)`` poses.
        reference: at most this many grasps to estimate the densities from (>= 2).

    Returns:
        ``(G,)`` float64: 0 for a non-finite pose (left out of the estimate); all ones when
        fewer than 2 poses are finite or the median density underflows to 0 (most grasps
        have no neighbour within tens of kernel widths: the set tells nothing).
    """
    T = np.asarray(grasps, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"grasps must be (G, 4, 4), got {T.shape}")
    if reference < 2:
        raise ValueError(f"reference must be at least 2 grasps, got {reference}")
    finite = np.isfinite(T).all(axis=(1, 2))
    F = T[finite]
    if len(F) < 2:
        return np.where(finite, 1.0, 0.0)
    m = min(len(F), int(reference))
    dens = grasp_density(F[:m])
    if len(F) > m:
        dens = np.concatenate([dens, grasp_density(F[m:], among=F[:m])])
    median = float(np.median(dens))
    out = np.zeros(len(T))
    out[finite] = dens / median if median > 0.0 else 1.0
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
