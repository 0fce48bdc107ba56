"""Grasp-and-shake evaluation in MuJoCo with a floating Franka Panda hand.

Scene: a floating hand (free body with gravity compensation, welded
to a mocap target that follows the scripted motion; driving the mocap body directly
fails because MuJoCo gives mocap bodies zero velocity, so friction would not carry the
object), two prismatic fingers (0-0.04 m, force actuators, damping, armature), and a
floating object made of convex mesh geoms. No table, no obstacles. Each finger is a pad at
the fingertip plus a receded finger body (``pad_geometry``; the Panda's finger face only
touches at its rubber pad). Gravity (world -z of the object frame) acts during the shake
by default, as in ACRONYM, so a label depends on the object's orientation relative to -z.
With ``gravity=False`` the test is SE(3)-invariant: the motion is scripted in the hand
frame, so moving the whole scene (object and grasps) by any rigid transform gives the same
labels.

Protocol per grasp, starting from the open hand at the grasp pose:

1. reject if any gripper geom touches the object at the open pose (``initial_collision``);
2. close the fingers with a constant force for ``close_time`` seconds;
3. shake for ``shake_time`` seconds: translation along the approach axis and rotation about
   a hand-frame axis through the grasp centre, each a sine under a smooth (Hann) window;
4. success = both finger pads touch the object in at least ``hold_fraction`` of the steps
   of the last ``hold_window`` seconds.

Failure reasons: ``initial_collision``; ``empty`` (no finger touched the object while
closing: nothing between the fingers); ``slipped`` (touched, but not held by both pads at
the end of closing: squeezed out or pushed away); ``dropped`` (held after closing, lost
while shaking). Each result also reports how far the object moved in the hand during
closing and during shaking (ACRONYM's ``object_motion_during_*``).

Batched: one model is compiled per object and every grasp is a rollout from its own
initial state with :func:`mujoco.rollout.rollout` (no Python step loop); closing and
shaking are two rollouts so that grasps which already failed do not pay for the shake.
Deterministic: each grasp starts from a fresh state, so results do not depend on batching.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
import trimesh
from mujoco import rollout as mj_rollout
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.transform import Rotation

from equigrasp import gripper as gr
from equigrasp.data.convex import convex_decomposition, validate_mesh
from equigrasp.sim.settings import REASONS, SimConfig, config_to_dict, parse_sim_overrides

__all__ = [
    "REASONS",
    "GraspEvaluation",
    "GraspResult",
    "GraspSimulator",
    "SimConfig",
    "SimObject",
    "as_sim_object",
    "build_scene_xml",
    "config_to_dict",
    "evaluate_grasps",
    "parse_sim_overrides",
    "validate_grasps",
]


@dataclass
class GraspResult:
    """Outcome of one simulated grasp.

    Attributes:
        success: the object is held by both pads at the end.
        reason: one of :data:`REASONS`.
        motion_closing_linear / motion_closing_angular: object displacement in the hand
            frame between the open pose and the end of closing (m / rad).
        motion_shaking_linear / motion_shaking_angular: the same between the end of
            closing and the end of shaking (NaN when the shake was not simulated).
        width: pad-to-pad opening at the end of closing (m; NaN if not simulated).
    """

    success: bool
    reason: str
    motion_closing_linear: float = float("nan")
    motion_closing_angular: float = float("nan")
    motion_shaking_linear: float = float("nan")
    motion_shaking_angular: float = float("nan")
    width: float = float("nan")


@dataclass
class GraspEvaluation:
    """Results of :func:`evaluate_grasps` as arrays (all of length G).

    Indexing or iterating gives :class:`GraspResult` objects.
    """

    success: np.ndarray  # (G,) bool
    reason: np.ndarray  # (G,) str
    motion_closing_linear: np.ndarray  # (G,) float64
    motion_closing_angular: np.ndarray
    motion_shaking_linear: np.ndarray
    motion_shaking_angular: np.ndarray
    width: np.ndarray
    config: SimConfig = field(default_factory=SimConfig)

    def __len__(self) -> int:
        return len(self.success)

    def __getitem__(self, i: int) -> GraspResult:
        return GraspResult(
            bool(self.success[i]),
            str(self.reason[i]),
            float(self.motion_closing_linear[i]),
            float(self.motion_closing_angular[i]),
            float(self.motion_shaking_linear[i]),
            float(self.motion_shaking_angular[i]),
            float(self.width[i]),
        )

    def __iter__(self):  # type: ignore[no-untyped-def]
        return (self[i] for i in range(len(self)))

    @property
    def results(self) -> list[GraspResult]:
        """The per-grasp results as a list."""
        return list(self)

    def counts(self) -> dict[str, int]:
        """Number of grasps per reason."""
        return {r: int(np.count_nonzero(self.reason == r)) for r in REASONS}

    def summary(self) -> dict[str, Any]:
        """Success rate and reason counts (JSON-serialisable)."""
        n = len(self)
        return {
            "n": n,
            "success_rate": float(self.success.mean()) if n else float("nan"),
            **self.counts(),
        }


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


# sensordata columns
_S_PAD_R, _S_PAD_L, _S_PALM = 0, 1, 2
_S_POS = slice(3, 6)
_S_QUAT = slice(6, 10)
_S_QR, _S_QL = 10, 11


def _mat2quat(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions (w, x, y, z)."""
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()  # x, y, z, w
    return q[:, [3, 0, 1, 2]].reshape(*R.shape[:-2], 4)


def _quat_angle(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Rotation angle between unit quaternions (..., 4) (w, x, y, z)."""
    d = np.abs(np.sum(q1 * q2, axis=-1))
    return 2.0 * np.arccos(np.clip(d, 0.0, 1.0))


def _axis_angle_mats(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(N,) angles about a unit ``axis`` -> (N, 3, 3) rotation matrices (Rodrigues)."""
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s = np.sin(angles)[:, None, None]
    c = np.cos(angles)[:, None, None]
    return np.eye(3) + s * K + (1.0 - c) * (K @ K)


def _shake_segment(
    c: SimConfig, n: int, duration: float, rot_axis: np.ndarray, trans_axis: np.ndarray
) -> np.ndarray:
    tau = (np.arange(n) + 1) * c.timestep
    window = np.sin(np.pi * tau / duration) ** 2 if duration > 0 else np.zeros(n)
    d = c.shake_translation * window * np.sin(2 * np.pi * c.shake_translation_freq * tau)
    th = c.shake_rotation * window * np.sin(2 * np.pi * c.shake_rotation_freq * tau)
    Rk = _axis_angle_mats(rot_axis / np.linalg.norm(rot_axis), th)
    center = np.array([0.0, 0.0, gr.GRASP_CENTER_Z])
    S = np.tile(np.eye(4), (n, 1, 1))
    S[:, :3, :3] = Rk
    # x -> center + Rk (x - center) + d * trans_axis
    S[:, :3, 3] = center - Rk @ center + d[:, None] * trans_axis
    return S


def shake_offsets(config: SimConfig) -> np.ndarray:
    """Hand-frame motion during the shake: (n_shake, 4, 4) transforms S(t).

    The mocap target at shake step k is ``T_grasp @ S[k]``. With ``shake_axes`` empty: a
    translation along the approach axis and a rotation about ``shake_rotation_axis``
    through the grasp centre (0, 0, GRASP_CENTER_Z), each a sine times a Hann window (zero
    velocity at both ends). With ``shake_axes`` (e.g. ``"zyx"``) the shake is split into
    equal segments, one per letter, each translating along and rotating about that
    hand-frame axis (through the grasp centre) under its own Hann window, as ACRONYM's
    shake along and about several axes.
    """
    c = config
    n = c.n_shake
    if not c.shake_axes:
        axis = np.asarray(c.shake_rotation_axis, dtype=np.float64)
        return _shake_segment(c, n, c.shake_time, axis, np.array([0.0, 0.0, 1.0]))
    k = len(c.shake_axes)
    bounds = np.linspace(0, n, k + 1).round().astype(int)
    segs = []
    for i, a in enumerate(c.shake_axes):
        e = np.eye(3)["xyz".index(a)]
        m = int(bounds[i + 1] - bounds[i])
        segs.append(_shake_segment(c, m, m * c.timestep, e, e))
    return np.concatenate(segs)


class GraspSimulator:
    """One compiled MuJoCo model for one object; evaluates any number of grasps.

    Args:
        obj: the object (see :func:`as_sim_object`), in the frame of the grasps.
        config: simulator settings.
    """

    def __init__(self, obj: Any, config: SimConfig | None = None) -> None:
        self.config = config or SimConfig()
        self.config.validate()
        self.object = as_sim_object(obj, self.config.decomposition)
        self.xml = build_scene_xml(self.object, self.config)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._hand_q = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "hand_free")]
        self._obj_q = m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "object_free")]
        self._spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self._nstate = mujoco.mj_stateSize(m, self._spec)
        self._ctrl_spec = (
            mujoco.mjtState.mjSTATE_CTRL
            | mujoco.mjtState.mjSTATE_MOCAP_POS
            | mujoco.mjtState.mjSTATE_MOCAP_QUAT
        )
        self._shake = shake_offsets(self.config)
        self._obj_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
        assert m.nsensordata == 12 and m.nu == 2 and m.nmocap == 1

    # -- helpers -------------------------------------------------------------------------
    def _initial_states(self, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Initial FULLPHYSICS states (G, nstate) and an initial-contact flag (G,)."""
        m, d = self.model, self.data
        G = len(T)
        states = np.empty((G, self._nstate))
        contact = np.zeros(G, dtype=bool)
        quats = _mat2quat(T[:, :3, :3])
        for g in range(G):
            mujoco.mj_resetData(m, d)
            d.qpos[self._hand_q : self._hand_q + 3] = T[g, :3, 3]
            d.qpos[self._hand_q + 3 : self._hand_q + 7] = quats[g]
            d.qpos[self._obj_q : self._obj_q + 7] = [0, 0, 0, 1, 0, 0, 0]
            d.mocap_pos[0] = T[g, :3, 3]
            d.mocap_quat[0] = quats[g]
            mujoco.mj_forward(m, d)
            contact[g] = d.sensordata[_S_PAD_R] + d.sensordata[_S_PAD_L] + d.sensordata[_S_PALM] > 0
            mujoco.mj_getState(m, d, states[g], self._spec)
        return states, contact

    def _controls(self, T: np.ndarray, phase: str) -> np.ndarray:
        """Open-loop controls (G, nstep, 2 + 3 + 4): finger forces, mocap pos, mocap quat."""
        c = self.config
        G = len(T)
        if phase == "close":
            n = c.n_close
            pose = np.repeat(T[:, None], n, axis=1)
        else:
            n = c.n_shake
            pose = T[:, None] @ self._shake[None]
        u = np.empty((G, n, 9))
        u[..., 0:2] = c.finger_force
        u[..., 2:5] = pose[..., :3, 3]
        u[..., 5:9] = _mat2quat(pose[..., :3, :3])
        return u

    def _rollout(
        self, states: np.ndarray, controls: np.ndarray, object_gravcomp: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        self.model.body_gravcomp[self._obj_body] = object_gravcomp
        out_state, out_sensor = mj_rollout.rollout(
            self.model,
            self.data,
            states,
            controls,
            control_spec=int(self._ctrl_spec),
        )
        return out_state, out_sensor

    # -- public --------------------------------------------------------------------------
    def evaluate(self, grasps: Any) -> GraspEvaluation:
        """Simulate grasps (G, 4, 4) in the object frame; see :func:`evaluate_grasps`."""
        T = validate_grasps(grasps)
        c = self.config
        G = len(T)
        nan = np.full(G, np.nan)
        res = GraspEvaluation(
            success=np.zeros(G, dtype=bool),
            reason=np.full(G, "initial_collision", dtype=object),
            motion_closing_linear=nan.copy(),
            motion_closing_angular=nan.copy(),
            motion_shaking_linear=nan.copy(),
            motion_shaking_angular=nan.copy(),
            width=nan.copy(),
            config=c,
        )
        for s in range(0, G, c.batch_size):
            self._evaluate_batch(T[s : s + c.batch_size], s, res)
        res.reason = res.reason.astype(str)
        return res

    def _evaluate_batch(self, T: np.ndarray, offset: int, res: GraspEvaluation) -> None:
        c = self.config
        states, in_contact = self._initial_states(T)
        free = np.flatnonzero(~in_contact)
        if len(free) == 0:
            return
        # Object pose in the hand frame at the open pose: inverse of the grasp.
        R0 = T[free, :3, :3]
        p0 = -np.einsum("gji,gj->gi", R0, T[free, :3, 3])
        q0 = _mat2quat(R0.transpose(0, 2, 1))
        st, sens = self._rollout(states[free], self._controls(T[free], "close"), 1.0)
        pads = (sens[:, :, _S_PAD_R] > 0) & (sens[:, :, _S_PAD_L] > 0)
        touched = ((sens[:, :, _S_PAD_R] + sens[:, :, _S_PAD_L]) > 0).any(axis=1)
        w = c.n_window
        held_close = pads[:, -w:].mean(axis=1) >= c.hold_fraction
        idx = offset + free
        end = sens[:, -1]
        res.motion_closing_linear[idx] = np.linalg.norm(end[:, _S_POS] - p0, axis=1)
        res.motion_closing_angular[idx] = _quat_angle(end[:, _S_QUAT], q0)
        q_open = gr.FINGER_BOX.lo[0]
        res.width[idx] = (q_open - end[:, _S_QR]) + (q_open - end[:, _S_QL])
        res.reason[idx] = np.where(touched, "slipped", "empty")
        go = np.flatnonzero(held_close)
        if len(go) == 0:
            return
        if c.n_shake == 0:
            res.success[idx[go]] = True
            res.reason[idx[go]] = "success"
            return
        _st2, sens2 = self._rollout(st[go, -1], self._controls(T[free][go], "shake"))
        pads2 = (sens2[:, :, _S_PAD_R] > 0) & (sens2[:, :, _S_PAD_L] > 0)
        ok = pads2[:, -w:].mean(axis=1) >= c.hold_fraction
        gidx = idx[go]
        res.success[gidx] = ok
        res.reason[gidx] = np.where(ok, "success", "dropped")
        e2 = sens2[:, -1]
        res.motion_shaking_linear[gidx] = np.linalg.norm(e2[:, _S_POS] - end[go, _S_POS], axis=1)
        res.motion_shaking_angular[gidx] = _quat_angle(e2[:, _S_QUAT], end[go, _S_QUAT])


def evaluate_grasps(obj: Any, grasps: Any, config: SimConfig | None = None) -> GraspEvaluation:
    """Simulate grasp-and-shake for each grasp on one object.

    Args:
        obj: the object: a procedural object (``.parts``), a list of convex parts
            (V_i, 3), a :class:`SimObject`, or a ``trimesh.Trimesh`` (repaired when not
            watertight, then convex decomposition, cached). Its frame is the frame of the
            grasps.
        grasps: (G, 4, 4) gripper poses (ACRONYM frame), or one (4, 4) pose.
        config: :class:`SimConfig`; defaults documented there.

    Returns:
        :class:`GraspEvaluation` with per-grasp arrays; index it for :class:`GraspResult`.

    Raises:
        ValueError: grasps of the wrong shape, with NaN, or not rigid transforms; an empty
            or degenerate object, or a mesh the repair cannot close.
    """
    T = validate_grasps(grasps)
    return GraspSimulator(obj, config).evaluate(T)
