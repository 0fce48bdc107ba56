"""Settings of the simulator and the labeller, importing no simulator: the
:class:`SimConfig` of :mod:`equigrasp.sim.mujoco_sim`, its ``KEY=VALUE`` parser, the
labelling defaults of :mod:`equigrasp.sim.generate` and :class:`RobustConfig`. The command
line builds its parsers from these without loading MuJoCo."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from equigrasp._typed import parse_assignments

__all__ = [
    "DEFAULT_COUNTS",
    "LABEL_CONE_DEG",
    "MESH_LABEL_CANDIDATES",
    "REASONS",
    "RobustConfig",
    "SimConfig",
    "config_to_dict",
    "parse_sim_overrides",
]

#: Possible values of :attr:`GraspResult.reason`.
REASONS = ("success", "initial_collision", "empty", "slipped", "dropped")


@dataclass(frozen=True)
class SimConfig:
    """Simulator settings. The defaults are the labelling defaults, calibrated against
    ACRONYM's own labels on the real mug (``python -m equigrasp.sim.agreement``): a
    grasp-and-shake test like ACRONYM's, plus gravity during the shake, sliding friction
    0.25 and the Panda pad geometry. ``SimConfig(gravity=False)`` gives the SE(3)-invariant test.

    Attributes:
        timestep: integration step (s). 1 ms, not 2 ms: at 2 ms the simulation
            of light objects has not converged in the timestep. A benchmark pencil weighs
            about 1 g at ACRONYM's density, and 16% of its labelled successes fail when moved
            by 1 mm along the closing axis, which a symmetric gripper closing on a floating
            object should not notice; at 1 ms 1% do, at 0.5 ms none. Laptops, mugs and bowls
            (24-237 g on average) stay at 98-100% at every step
            (``docs/results/sim_timestep_convergence.txt``). Benchmarks v1 and v2 were
            labelled at 2 ms (their manifests record it); ``timestep=0.002`` reproduces that.
        close_time: closing phase (s).
        shake_time: shaking phase (s).
        shake_translation: amplitude of the translation along the approach axis (m).
        shake_translation_freq: its frequency (Hz).
        shake_rotation: amplitude of the rotation (rad).
        shake_rotation_freq: its frequency (Hz).
        shake_rotation_axis: rotation axis in the hand frame (normalised; default: y, the
            axis normal to the plane of the fingers), through the grasp centre.
        hold_window: length of the final window for the success test (s).
        hold_fraction: fraction of the window's steps with both pads in contact.
        finger_force: closing force of each finger actuator (N).
        finger_damping: finger joint damping (N s / m).
        finger_armature: finger joint armature (kg); lighter fingers chatter.
        finger_mass: mass of each finger (kg).
        hand_mass: mass of the hand (kg).
        weld_solref: solref of the hand-to-mocap weld.
        friction: sliding, torsional, rolling friction (every geom).
        condim: contact dimensionality.
        solref, solimp: contact (and finger joint limit) solver parameters.
        impratio: ratio of frictional to normal constraint impedance (elliptic cone).
        density: object density (kg/m^3); ACRONYM uses 150.
        object_mass: if set, the object mass (kg) overrides ``density``.
        gravity: simulate gravity (world -z of the object frame) during the shake; on by
            default (the labelling default: ACRONYM shook its objects under gravity). While
            closing, the object's weight is compensated (the object does not fall before
            the fingers reach it). With gravity the label depends on the object's
            orientation relative to -z, as ACRONYM's labels do, and the test is only
            invariant to rotations about z and to translations; set ``gravity=False`` for
            the fully SE(3)-invariant test (the invariance tests do).
        gravity_value: magnitude of gravity (m/s^2).
        batch_size: grasps per :func:`mujoco.rollout.rollout` call (memory bound).
        decomposition: convex decomposition method for plain meshes (``auto``/``split``/
            ``coacd``).
        pad_geometry: model each finger as a pad at the fingertip (x = 0.0399, the last
            ``pad_height`` of the finger, ``+-pad_half_width`` wide) and the rest of the
            finger with its inner face receded by ``finger_recess``, as the real Panda
            finger (whose inner face recedes ~2.5 mm towards the palm). Off: each finger
            is one box (the old model, which holds almost any antipodal grasp).
        pad_half_width: half width (y) of the pad's contact face (m). The real rubber pad
            is ~0.009; the default 0.003 is an *effective* width, calibrated on ACRONYM's
            mug labels (a wide object contacted off the pad centre is squeezed out, as in
            ACRONYM's FleX runs).
        pad_height: pad length along the approach axis (m), real ~0.018.
        finger_recess: recess of the finger's inner face above the pad (m).
        pad_friction: friction of the pad geoms (MuJoCo combines by the maximum, so this
            can only raise the pad's friction above ``friction``); None: ``friction``.
        shake_axes: ``""`` (default) the single-axis shake above; else letters of
            ``xyz``: one shake segment per letter, translating along and rotating about
            that hand axis (ACRONYM-style shake along and about several axes).
    """

    timestep: float = 0.001
    close_time: float = 0.5
    shake_time: float = 1.0
    shake_translation: float = 0.02
    shake_translation_freq: float = 2.5
    shake_rotation: float = 0.15
    shake_rotation_freq: float = 2.0
    shake_rotation_axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
    hold_window: float = 0.05
    hold_fraction: float = 0.5
    finger_force: float = 40.0
    finger_damping: float = 400.0
    finger_armature: float = 0.5
    finger_mass: float = 0.015
    hand_mass: float = 0.73
    weld_solref: tuple[float, float] = (0.01, 1.0)
    friction: tuple[float, float, float] = (0.25, 0.005, 1e-4)
    condim: int = 4
    solref: tuple[float, float] = (0.004, 1.0)
    solimp: tuple[float, float, float] = (0.95, 0.99, 0.001)
    impratio: float = 10.0
    density: float = 150.0
    object_mass: float | None = None
    gravity: bool = True
    gravity_value: float = 9.81
    batch_size: int = 64
    decomposition: str = "auto"
    pad_geometry: bool = True
    pad_half_width: float = 0.003
    pad_height: float = 0.018
    finger_recess: float = 0.0025
    pad_friction: tuple[float, float, float] | None = None
    shake_axes: str = ""

    @property
    def n_close(self) -> int:
        """Number of closing steps."""
        return round(self.close_time / self.timestep)

    @property
    def n_shake(self) -> int:
        """Number of shaking steps."""
        return round(self.shake_time / self.timestep)

    @property
    def n_window(self) -> int:
        """Number of steps in the final success window."""
        return max(1, round(self.hold_window / self.timestep))

    def validate(self) -> None:
        """Raise ``ValueError`` on inconsistent settings."""
        if self.timestep <= 0 or self.close_time <= 0 or self.shake_time < 0:
            raise ValueError("timestep and close_time must be > 0, shake_time >= 0")
        if not 0.0 < self.hold_fraction <= 1.0:
            raise ValueError("hold_fraction must be in (0, 1]")
        if self.n_window > self.n_close + self.n_shake:
            raise ValueError("hold_window is longer than the simulation")
        if any(a not in "xyz" for a in self.shake_axes):
            raise ValueError("shake_axes must be letters from 'xyz'")
        if self.batch_size < 1:
            raise ValueError("batch_size must be >= 1")
        if self.finger_force <= 0:
            raise ValueError("finger_force must be > 0")
        if np.linalg.norm(self.shake_rotation_axis) == 0:
            raise ValueError("shake_rotation_axis must be non-zero")
        if not self.density > 0 or (self.object_mass is not None and not self.object_mass > 0):
            raise ValueError("density and object_mass must be > 0")


#: The paper's object counts per split, in the order of CATEGORIES.
DEFAULT_COUNTS: dict[str, tuple[int, int, int, int]] = {
    "train": (105, 54, 21, 50),
    "val": (35, 18, 7, 16),
    "test": (35, 22, 10, 16),
}


# Candidates for labelling use a wider antipodal cone than AntipodalConfig's default (15
# deg): at 15 deg 83-100% of pre-filtered candidates succeed, so labels barely separate
# good from bad grasps; at 40 deg 64-97% do (measured on 2 objects per category).
LABEL_CONE_DEG = 40.0

#: Candidates per mesh of ``equigrasp label`` (user meshes and the real set).
MESH_LABEL_CANDIDATES = 800


@dataclasses.dataclass(frozen=True)
class RobustConfig:
    """Robust labels (module docstring): ``trials`` perturbed copies per exact-pose success.

    Attributes:
        trials: copies per successful candidate; 0 turns robust labelling off.
        position_std: Gaussian position noise per axis (m).
        rotation_std_deg: Gaussian rotation noise per axis (degrees), about the grasp centre.
        min_fraction: share of the copies that must succeed for the label to stay a success.
    """

    trials: int = 0
    position_std: float = 0.001
    rotation_std_deg: float = 1.0
    min_fraction: float = 1.0

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad field."""
        if self.trials < 0:
            raise ValueError(f"robust trials must be >= 0, got {self.trials}")
        if self.position_std < 0 or self.rotation_std_deg < 0:
            raise ValueError("robust position and rotation noise must be >= 0")
        if not 0.0 < self.min_fraction <= 1.0:
            raise ValueError(f"robust min fraction must be in (0, 1], got {self.min_fraction}")


def config_to_dict(config: SimConfig) -> dict[str, Any]:
    """JSON-serialisable form of a :class:`SimConfig` (for manifests)."""
    return asdict(config)


def parse_sim_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``KEY=VALUE`` strings -> a dict of :class:`SimConfig` fields with typed values.

    Tuples are comma-separated (``friction=0.5,0.005,1e-4``); ``none`` clears an optional
    field (``object_mass=none``). The result is checked by building the config, so a bad
    key or value raises ``ValueError`` naming it.
    """
    out = parse_assignments(items, SimConfig, "simulator setting")
    replace(SimConfig(), **out).validate()
    return out
