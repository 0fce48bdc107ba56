"""Grasp-and-shake evaluation in MuJoCo with a floating Franka Panda hand.

Scene (built by :mod:`equigrasp.sim.scene`): a floating hand (free body with gravity
compensation, welded to a mocap target that follows the scripted motion; driving the mocap
body directly fails because MuJoCo gives mocap bodies zero velocity, so friction would not
carry the object), two prismatic fingers (0-0.04 m, force actuators, damping, armature),
and a floating object made of convex mesh geoms. No table, no obstacles. Each finger is a
pad at the fingertip plus a receded finger body (``pad_geometry``; the Panda's finger face
only touches at its rubber pad). Gravity (world -z of the object frame) acts during the
shake by default, as in ACRONYM, so a label depends on the object's orientation relative
to -z. With ``gravity=False`` the test is SE(3)-invariant: the motion is scripted in the
hand frame, so moving the whole scene (object and grasps) by any rigid transform gives the
same labels.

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

from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout
from scipy.spatial.transform import Rotation

from equigrasp import gripper as gr
from equigrasp.sim.scene import (
    _S_PAD_L,
    _S_PAD_R,
    _S_PALM,
    SimObject,
    as_sim_object,
    build_scene_xml,
    validate_grasps,
)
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
