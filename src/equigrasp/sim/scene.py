"""The scene of the grasp-and-shake test (:mod:`equigrasp.sim.mujoco_sim`): the object as
convex parts (:class:`SimObject`, from procedural objects, meshes or part lists), checks of
grasp poses, and the MJCF of the floating Panda hand and the object. Builds text only; the
simulator compiles and runs it."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError

from equigrasp import gripper as gr
from equigrasp.data.convex import convex_decomposition, validate_mesh
from equigrasp.sim.settings import SimConfig

__all__ = ["SimObject", "as_sim_object", "build_scene_xml", "validate_grasps"]


@dataclass
class SimObject:
    """A rigid object for the simulator: a union of convex parts in its own frame.

    Attributes:
        parts: list of (V_i, 3) float64 vertex arrays (each part = convex hull of them).
        name: a label for messages.
    """

    parts: list[np.ndarray]
    name: str = "object"

    def __post_init__(self) -> None:
        if len(self.parts) == 0:
            raise ValueError(f"object {self.name!r} has no convex parts")
        clean = []
        for i, p in enumerate(self.parts):
            a = np.asarray(p, dtype=np.float64)
            if a.ndim != 2 or a.shape[1] != 3 or len(a) < 4:
                raise ValueError(f"part {i} of {self.name!r} must be (V>=4, 3), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"part {i} of {self.name!r} has non-finite vertices")
            try:
                vol = ConvexHull(a).volume
            except QhullError as exc:
                raise ValueError(f"part {i} of {self.name!r} is degenerate (flat)") from exc
            if vol <= 1e-15:
                raise ValueError(f"part {i} of {self.name!r} has zero volume")
            clean.append(a)
        self.parts = clean

    def transformed(self, T: np.ndarray) -> SimObject:
        """The object moved by the rigid transform ``T`` (4, 4)."""
        T = np.asarray(T, dtype=np.float64)
        return SimObject([p @ T[:3, :3].T + T[:3, 3] for p in self.parts], self.name)

    @property
    def points(self) -> np.ndarray:
        """All part vertices stacked, (sum V_i, 3)."""
        return np.concatenate(self.parts)


def as_sim_object(obj: Any, decomposition: str = "auto") -> SimObject:
    """Convert an object description to a :class:`SimObject`.

    Accepts a :class:`SimObject`; anything with a ``parts`` attribute (a procedural object);
    a list of (V, 3) arrays (convex parts); or a ``trimesh.Trimesh`` (convex-decomposed and
    the result cached, see :mod:`equigrasp.data.convex`; a mesh that is not a closed volume
    is first repaired by :func:`equigrasp.data.repair.ensure_watertight`, within 1 mm).
    """
    if isinstance(obj, SimObject):
        return obj
    name = str(getattr(obj, "name", "object"))
    if hasattr(obj, "parts") and obj.parts is not None:
        return SimObject([np.asarray(p, dtype=np.float64) for p in obj.parts], name)
    if isinstance(obj, trimesh.Trimesh):
        validate_mesh(obj, need_watertight=False)
        if not obj.is_volume:  # holes, slivers, flipped faces: repaired within 1 mm
            from equigrasp.data.repair import ensure_watertight

            obj = ensure_watertight(obj)
        if obj.is_convex:
            return SimObject([np.asarray(obj.vertices, dtype=np.float64)], name)
        return SimObject(convex_decomposition(obj, method=decomposition), name)
    if isinstance(obj, Sequence) and not isinstance(obj, str | bytes):
        return SimObject([np.asarray(p, dtype=np.float64) for p in obj], name)
    raise ValueError(
        f"cannot simulate an object of type {type(obj).__name__}: pass convex parts, an "
        "object with .parts, or a watertight trimesh.Trimesh"
    )


def validate_grasps(grasps: Any, tol: float = 1e-4) -> np.ndarray:
    """Check and return grasps as a (G, 4, 4) float64 array.

    Raises ``ValueError`` for a wrong shape, non-finite values, a rotation block that is
    not orthonormal with determinant +1 (within ``tol``), or a last row other than
    ``[0, 0, 0, 1]``. A single (4, 4) pose is promoted to (1, 4, 4).
    """
    T = np.asarray(grasps, dtype=np.float64)
    if T.ndim == 2:
        T = T[None]
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"grasps must have shape (G, 4, 4), got {np.shape(grasps)}")
    if not np.all(np.isfinite(T)):
        bad = np.flatnonzero(~np.isfinite(T).all(axis=(1, 2)))
        raise ValueError(f"grasps contain NaN/inf (first bad index {int(bad[0])})")
    R = T[:, :3, :3]
    ortho = np.abs(R.transpose(0, 2, 1) @ R - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R) if len(T) else np.zeros(0)
    bottom = np.abs(T[:, 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1)
    bad = np.flatnonzero((ortho > tol) | (np.abs(det - 1.0) > tol) | (bottom > tol))
    if len(bad):
        raise ValueError(
            f"{len(bad)} grasp(s) are not rigid transforms (rotation not orthonormal with "
            f"det +1, or last row not [0, 0, 0, 1]); first bad index {int(bad[0])}"
        )
    return T


def _fmt(values: Any) -> str:
    return " ".join(repr(float(v)) for v in np.ravel(values))


def build_scene_xml(obj: SimObject, config: SimConfig) -> str:
    """MJCF of the hand, the mocap target and the object (object frame = world frame)."""
    c = config
    gravity = f"0 0 {-c.gravity_value!r}" if c.gravity else "0 0 0"
    palm = gr.PALM_BOX
    right, left = gr.finger_boxes()
    pf = "" if c.pad_friction is None else f' friction="{_fmt(c.pad_friction)}"'
    if c.pad_geometry:
        hi = gr.FINGER_BOX.hi
        pad = gr.Box(
            (gr.FINGER_BOX.lo[0], -c.pad_half_width, hi[2] - c.pad_height),
            (hi[0], c.pad_half_width, hi[2]),
        )
        rp, rb = gr.finger_parts(pad, c.finger_recess)
        geoms_r = [("pad_r", rp), ("body_r", rb)]
        geoms_l = [("pad_l", rp.mirrored_x()), ("body_l", rb.mirrored_x())]
    else:
        geoms_r, geoms_l = [("pad_r", right)], [("pad_l", left)]

    def fgeoms(items: list[tuple[str, gr.Box]]) -> str:
        return "\n".join(
            f'        <geom name="{n}" class="gripper" type="box" pos="{_fmt(b.center)}" '
            f'size="{_fmt(b.half_size)}" mass="0"{pf if n.startswith("pad") else ""}/>'
            for n, b in items
        )

    if c.object_mass is not None:
        total = sum(ConvexHull(p).volume for p in obj.parts)
        density = float(c.object_mass) / total
    else:
        density = c.density
    assets = "\n".join(
        f'    <mesh name="part{i}" vertex="{_fmt(p)}"/>' for i, p in enumerate(obj.parts)
    )
    obj_geoms = "\n".join(
        f'      <geom name="obj{i}" type="mesh" mesh="part{i}" class="object" '
        f'density="{density!r}"/>'
        for i in range(len(obj.parts))
    )
    fm = c.finger_mass
    finger_inertia = _fmt(fm / 12.0 * np.array([0.02**2 + 0.05**2] * 3))
    hand_inertia = _fmt(
        c.hand_mass / 12.0 * np.array([0.06**2 + 0.09**2, 0.2**2 + 0.09**2, 0.2**2 + 0.06**2])
    )
    joint_common = (
        f'type="slide" range="0 {gr.FINGER_TRAVEL!r}" limited="true" '
        f'damping="{c.finger_damping!r}" armature="{c.finger_armature!r}" '
        f'solreflimit="{_fmt(c.solref)}" solimplimit="{_fmt(c.solimp)}"'
    )
    return f"""<mujoco model="panda_grasp">
  <compiler angle="radian" boundmass="1e-6" boundinertia="1e-12"/>
  <option timestep="{c.timestep!r}" integrator="implicitfast" solver="Newton" cone="elliptic"
          impratio="{c.impratio!r}" gravity="{gravity}"/>
  <default>
    <geom condim="{c.condim}" friction="{_fmt(c.friction)}" solref="{_fmt(c.solref)}"
          solimp="{_fmt(c.solimp)}"/>
    <default class="gripper"><geom contype="1" conaffinity="2"/></default>
    <default class="object"><geom contype="2" conaffinity="1"/></default>
  </default>
  <asset>
{assets}
  </asset>
  <worldbody>
    <body name="target" mocap="true"/>
    <body name="hand" gravcomp="1">
      <freejoint name="hand_free"/>
      <inertial pos="0 0 0.03" mass="{c.hand_mass!r}" diaginertia="{hand_inertia}"/>
      <geom name="palm" class="gripper" type="box" pos="{_fmt(palm.center)}"
            size="{_fmt(palm.half_size)}" mass="0"/>
      <body name="finger_r" gravcomp="1">
        <joint name="finger_r" axis="-1 0 0" {joint_common}/>
        <inertial pos="{_fmt(right.center)}" mass="{fm!r}" diaginertia="{finger_inertia}"/>
{fgeoms(geoms_r)}
      </body>
      <body name="finger_l" gravcomp="1">
        <joint name="finger_l" axis="1 0 0" {joint_common}/>
        <inertial pos="{_fmt(left.center)}" mass="{fm!r}" diaginertia="{finger_inertia}"/>
{fgeoms(geoms_l)}
      </body>
    </body>
    <body name="object" gravcomp="0">
      <freejoint name="object_free"/>
{obj_geoms}
    </body>
  </worldbody>
  <equality>
    <weld body1="target" body2="hand" relpose="0 0 0 1 0 0 0" solref="{_fmt(c.weld_solref)}"/>
  </equality>
  <actuator>
    <motor name="close_r" joint="finger_r" ctrllimited="true" ctrlrange="0 {c.finger_force!r}"/>
    <motor name="close_l" joint="finger_l" ctrllimited="true" ctrlrange="0 {c.finger_force!r}"/>
  </actuator>
  <sensor>
    <contact name="c_pad_r" body1="finger_r" body2="object" data="found"/>
    <contact name="c_pad_l" body1="finger_l" body2="object" data="found"/>
    <contact name="c_palm" geom1="palm" body2="object" data="found"/>
    <framepos name="obj_pos" objtype="xbody" objname="object" reftype="xbody" refname="hand"/>
    <framequat name="obj_quat" objtype="xbody" objname="object" reftype="xbody" refname="hand"/>
    <jointpos name="q_r" joint="finger_r"/>
    <jointpos name="q_l" joint="finger_l"/>
  </sensor>
</mujoco>
"""


# sensordata columns (the order of the <sensor> block above)
_S_PAD_R, _S_PAD_L, _S_PALM = 0, 1, 2
