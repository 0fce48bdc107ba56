"""Grasps for a point cloud, numpy in and numpy out: :class:`GraspGenerator` and :class:`Grasps`.

Example::

    from equigrasp import GraspGenerator

    gen = GraspGenerator.from_pretrained()          # "full", the default model, on the CPU
    grasps = gen.predict(points, num_grasps=100, seed=0)   # points: (N, 3) metres
    grasps.poses            # (G, 4, 4) hand poses in the cloud's frame
    grasps.position, grasps.quaternion             # (G, 3), (G, 4) x y z w (ROS order)

Every cloud goes through :func:`equigrasp.data.pointcloud.prepare_cloud` first (the same
checks as ``equigrasp sample`` and the demo): its shape is checked as given, NaN/inf and
degenerate clouds are refused, its size is compared with the model's training clouds, and it
is brought to the model's training point count before anything costs O(N^2). The model's
output is checked too: no pose is ever non-finite, and grasps far from the cloud are dropped
(or, when most are, refused). :meth:`equigrasp.EquiGraspFlow.sample` stays the exact,
unchecked low-level call.

Models. ``from_pretrained`` loads a shipped model or any model folder through
:func:`equigrasp.baselines.load_model`: EquiGraspFlow, or a baseline trained with
``equigrasp train`` (``model.type`` ``graspnet`` or ``se3dif``). ``guidance``, ``steps`` and
``solver`` of :meth:`GraspGenerator.predict` are EquiGraspFlow's ODE options: a baseline
samples with its own sampler (6-DOF GraspNet decodes latents, SE(3)-DiF runs its Langevin
schedule), so setting any of them for a baseline is a one-line ``ValueError`` (leave them
``None``), as in ``equigrasp evaluate``.

Frames (those of the training data, ACRONYM's Panda hand): a pose maps hand coordinates to
the cloud's frame; its origin is at the hand base, +z is the approach direction and x the
finger-closing direction; the point between the finger pads (the TCP) is at
``z = GRASP_CENTER_Z`` (0.1034 m) of the hand. A robot description whose hand frame closes
along y (franka_description's ``panda_hand``) differs by a rotation of 90 degrees about z
(either sign: the hand is symmetric under a half-turn).
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import expit

from equigrasp.data.pointcloud import (
    MAX_MODEL_POINTS,
    MIN_DISTINCT_POINTS,
    PreparedCloud,
    point_spacing,
    prepare_cloud,
)
from equigrasp.gripper import (
    FINGER_BOX,
    GRASP_CENTER_Z,
    MAX_OPENING,
    collision_boxes,
    next_draw_size,
    palm_gaps,
    points_in_gripper,
    relative_density,
)

__all__ = [
    "COLLISION_MARGIN",
    "DENSITY_DRAW",
    "DENSITY_FLOOR",
    "FAR_TCP_DISTANCE",
    "FLOW_DEFAULTS",
    "MAX_GRASPS",
    "PALM_SPACINGS",
    "PREGRASP_DISTANCE",
    "REFINE_STEPS",
    "TRAINING_SPREAD",
    "GraspGenerationError",
    "GraspGenerator",
    "Grasps",
    "baseline_type",
    "min_model_points",
    "training_card",
]

#: Most grasps per call (about 40 s of CPU time for the default model).
MAX_GRASPS = 10_000
#: ``predict``'s default ``density_floor``, chosen on benchmark v4's val split
#: (docs/notes/grasp_density.md).
DENSITY_FLOOR = 0.22
#: ``predict``'s refinement steps on a model's grasp evaluator where it has one, chosen on
#: benchmark v4's val split (docs/notes/grasp_evaluator.md).
REFINE_STEPS = 4
#: With ``density_floor``, ``predict``'s first draw holds at least this many grasps.
DENSITY_DRAW = 100
#: Default distance (m) by which pre-grasp poses are backed off along the approach axis.
PREGRASP_DISTANCE = 0.10
#: ``predict``'s collision-filter margin (m), chosen on benchmark v4's val split, on whole
#: clouds and on partial views (docs/notes/collision_filter.md).
COLLISION_MARGIN = 0.003
#: ``predict``'s default ``palm_spacings``, chosen on benchmark v4's val split
#: (docs/notes/palm_clearance.md).
PALM_SPACINGS = 1.0
#: A grasp whose TCP is farther than this (m) from every cloud point is "far off" and
#: dropped. On the built-in benchmark's test objects the largest such distance is 0.019 m for
#: ``full`` on full clouds and 0.111 m for ``partial`` on partial views (grasps on the
#: unseen side).
FAR_TCP_DISTANCE = 0.15
#: Largest principal standard deviation (m) of the built-in benchmark's training clouds
#: (benchmark v1 train split, ``benchmarks/training_cloud_range.py``): for models without a
#: card.
TRAINING_SPREAD: dict[str, tuple[float, float]] = {
    "full": (0.0262, 0.1326),
    "partial": (0.0266, 0.1385),
}
_TRAINING_POINTS = {"full": 1024, "partial": 512}
#: EquiGraspFlow's ODE options of :meth:`GraspGenerator.predict` and their defaults.
FLOW_DEFAULTS: dict[str, Any] = {"guidance": 2.0, "steps": 12, "solver": "rkmk4"}
# Closing region between the open finger pads, in the hand frame.
_BETWEEN_X = FINGER_BOX.lo[0]
_BETWEEN_Y = FINGER_BOX.hi[1]
_BETWEEN_Z = (FINGER_BOX.lo[2], FINGER_BOX.hi[2])


class GraspGenerationError(ValueError):
    """The model gave (mostly) non-finite or far-off grasps for a cloud that passed the
    input checks: the cloud is probably unlike the training clouds."""


#: The fields of :class:`Grasps` that describe the call, not one grasp each.
_PER_CALL = (
    "pregrasp_distance",
    "points",
    "requested",
    "draws",
    "refine_steps",
    "min_score",
    "palm_clearance",
)


@dataclass(frozen=True)
class Grasps:
    """Grasps for one cloud (all ``float64`` metres, the cloud's frame; ``G`` grasps).

    Attributes:
        poses: ``(G, 4, 4)`` hand poses (origin at the hand base, +z approach, x closing).
        position: ``(G, 3)`` the poses' translations (the hand base).
        quaternion: ``(G, 4)`` the poses' rotations as unit quaternions ``x y z w`` (ROS
            order, ``w >= 0``).
        tcp: ``(G, 4, 4)`` the poses moved to the point between the pads (``GRASP_CENTER_Z``
            along +z); same rotations.
        pregrasp: ``(G, 4, 4)`` the poses backed off by ``pregrasp_distance`` along -z.
        width: ``(G,)`` estimated opening (m): twice the largest ``|x|`` of the cloud points
            between the open fingers (the opening at which the symmetric fingers first touch
            them), ``MAX_OPENING`` when none are there; a partial view can hide part of the
            object, so it can be underestimated.
        points_between: ``(G,)`` cloud points between the open fingers.
        collision_points: ``(G,)`` cloud points inside the open hand's collision boxes
            (``equigrasp.gripper``), or ``None`` when not asked for.
        table_clearance: ``(G,)`` the lowest hand-box corner's height above the table plane
            (m, negative below it), or ``None`` without a table.
        valid: ``(G,)`` passed every filter asked for (all ``True`` without filters), but
            ``min_score``: a grasp filled in from under it is valid, its ``score`` lower.
        pregrasp_distance: the back-off of ``pregrasp`` (m).
        points: ``(n, 3)`` the cloud the model was given.
        requested: grasps asked for.
        draws: the model's draws made to fill ``requested`` through the filters.
        density: ``(G,)`` each grasp's density among all grasps drawn, over their median
            (:func:`~equigrasp.gripper.relative_density`; of the drawn pose when refined),
            or ``None`` without the density floor.
        score: ``(G,)`` the grasp evaluator's success probability, or ``None`` when the
            evaluator was not used (``predict``'s ``rank``, ``min_score``, ``refine``).
        refine_steps: the refinement steps taken on the evaluator's score (0: none).
        min_score: the evaluator's success probability a grasp needed to pass (``None``:
            no such test).
        palm_clearance: the least room (m) a valid grasp's palm had in front of it
            (``predict``'s ``palm_spacings`` times the cloud's point spacing; ``None``: no
            such test).
    """

    poses: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    tcp: np.ndarray
    pregrasp: np.ndarray
    width: np.ndarray
    points_between: np.ndarray
    collision_points: np.ndarray | None
    table_clearance: np.ndarray | None
    valid: np.ndarray
    pregrasp_distance: float
    points: np.ndarray
    requested: int
    draws: int = 1
    density: np.ndarray | None = None
    score: np.ndarray | None = None
    refine_steps: int = 0
    min_score: float | None = None
    palm_clearance: float | None = None

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def approach(self) -> np.ndarray:
        """``(G, 3)`` unit approach directions (the poses' z axes)."""
        return self.poses[:, :3, 2]

    @property
    def closing(self) -> np.ndarray:
        """``(G, 3)`` unit finger-closing directions (the poses' x axes)."""
        return self.poses[:, :3, 0]

    def __getitem__(self, index: Any) -> Grasps:
        """The grasps selected by ``index`` (a mask, indices or a slice), as ``Grasps``."""
        idx = np.arange(len(self))[index]
        idx = np.atleast_1d(idx)
        per_grasp = {
            f.name: getattr(self, f.name)[idx]
            for f in fields(self)
            if f.name not in _PER_CALL and getattr(self, f.name) is not None
        }
        return replace(self, **per_grasp)

    def filtered(self) -> Grasps:
        """Only the grasps that passed the filters (``self[self.valid]``)."""
        return self[self.valid]


def _rotations_to_quaternions(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest rotations ``(G, 3, 3)`` (float64) and their ``x y z w`` quaternions ``(G, 4)``."""
    from scipy.spatial.transform import Rotation

    if len(R) == 0:
        return np.zeros((0, 3, 3)), np.zeros((0, 4))
    rot = Rotation.from_matrix(R)
    q = rot.as_quat()  # scalar last: x y z w
    q = np.where(q[:, 3:4] < 0.0, -q, q)
    return rot.as_matrix(), q


def _draw_seed(seed: int, draw: int) -> int:
    """The torch seed of ``predict``'s draw ``draw``: ``seed`` itself for the first."""
    if draw == 0:
        return seed
    return int(np.random.SeedSequence([abs(seed), int(seed < 0), draw]).generate_state(1)[0])


def _local(points: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """``points (N, 3)`` in each hand frame of ``poses (C, 4, 4)``: ``(C, N, 3)``."""
    R, t = poses[:, :3, :3], poses[:, :3, 3]
    return np.einsum("nj,cji->cni", points, R) - np.einsum("cj,cji->ci", t, R)[:, None, :]


def _between_fingers(
    points: np.ndarray, poses: np.ndarray, chunk: int = 32
) -> tuple[np.ndarray, np.ndarray]:
    """Opening estimate ``(G,)`` and points between the open fingers ``(G,)``."""
    width = np.full(len(poses), MAX_OPENING)
    count = np.zeros(len(poses), dtype=np.int64)
    for s in range(0, len(poses), chunk):
        loc = _local(points, poses[s : s + chunk])
        inside = (
            (np.abs(loc[..., 0]) <= _BETWEEN_X)
            & (np.abs(loc[..., 1]) <= _BETWEEN_Y)
            & (loc[..., 2] >= _BETWEEN_Z[0])
            & (loc[..., 2] <= _BETWEEN_Z[1])
        )
        count[s : s + chunk] = inside.sum(1)
        half = np.where(inside, np.abs(loc[..., 0]), -np.inf).max(1)
        width[s : s + chunk] = np.where(
            np.isfinite(half), np.minimum(2.0 * half, MAX_OPENING), MAX_OPENING
        )
    return width, count


def _table_clearance(poses: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """Height (m) of the lowest corner of the open hand's boxes above ``plane`` ``(4,)``."""
    corners = []
    for b in collision_boxes():
        lo, hi = np.asarray(b.lo), np.asarray(b.hi)
        for mask in range(8):
            corners.append(np.where([(mask >> k) & 1 for k in range(3)], hi, lo))
    c = np.asarray(corners)  # (24, 3)
    world = np.einsum("gij,kj->gki", poses[:, :3, :3], c) + poses[:, None, :3, 3]
    return (world @ plane[:3] + plane[3]).min(1)


def _check_plane(table_plane: Any, cloud: np.ndarray) -> np.ndarray:
    """``table_plane`` ``(a, b, c, d)`` (``a x + b y + c z + d = 0``, normal towards the
    object) normalised to a unit normal; refused when malformed or when the cloud is mostly
    below it."""
    try:
        plane = np.asarray(table_plane, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"table_plane: expected 4 numbers (a, b, c, d), got {table_plane!r}"
        ) from exc
    if plane.shape != (4,) or not np.isfinite(plane).all():
        raise ValueError(
            f"table_plane: expected 4 finite numbers (a, b, c, d) of a x + b y + c z + d = 0, "
            f"got {table_plane!r}"
        )
    norm = float(np.linalg.norm(plane[:3]))
    if norm < 1e-12:
        raise ValueError("table_plane: the normal (a, b, c) is zero")
    plane = plane / norm
    height = cloud @ plane[:3] + plane[3]
    if float(np.median(height)) < 0.0:
        raise ValueError(
            "table_plane: most of the cloud lies below the plane; its normal (a, b, c) must "
            "point from the table towards the object (negate all four numbers)"
        )
    return plane


def _positive_int(value: Any, name: str, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if value < 1 or (hi is not None and value > hi):
        bound = f"in [1, {hi}]" if hi is not None else ">= 1"
        raise ValueError(f"{name} must be {bound}, got {value}")
    return int(value)


def baseline_type(model: Any) -> str | None:
    """``"graspnet"`` or ``"se3dif"`` for a baseline model object, ``None`` for
    EquiGraspFlow (and for any other model with EquiGraspFlow's ``sample`` keywords)."""
    from equigrasp.baselines import model_type_of

    try:
        kind = model_type_of(model)
    except ValueError:
        return None
    return None if kind == "equigraspflow" else kind


def min_model_points(model: Any) -> int:
    """Fewest distinct points a cloud needs for ``model``: ``MIN_DISTINCT_POINTS``, and
    ``k + 1`` for a kNN graph of ``k`` neighbours besides the point itself (EquiGraspFlow,
    SE(3)-DiF), or the first set abstraction's ``npoint`` FPS centres (6-DOF GraspNet:
    distinct centres; its ball queries pad short neighbourhoods, so need no count)."""
    cfg = getattr(model, "config", None)
    k = getattr(cfg, "k", None)
    if k is not None:
        return max(MIN_DISTINCT_POINTS, int(k) + 1)
    npoint = getattr(cfg, "npoint", None)
    if npoint:
        return max(MIN_DISTINCT_POINTS, int(npoint[0]))
    return MIN_DISTINCT_POINTS


def _read_model_config(model_dir: Path) -> dict[str, Any]:
    try:
        cfg = json.loads((model_dir / "config.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    return cfg if isinstance(cfg, dict) else {}


def training_card(model_dir: Path) -> dict[str, Any]:
    """The card of the model in ``model_dir`` as :class:`GraspGenerator` uses it, read from
    its ``config.json`` without loading the weights: :func:`equigrasp.pretrained.model_card`
    with ``points`` (the training point count) and ``training_spread_m`` always set. Without
    them in the card (a run's ``best/`` or ``latest/``, any baseline) both come from the
    training config saved in its metadata (``data.cloud``, ``data.num_points``), else the
    full-cloud defaults."""
    cfg = _read_model_config(model_dir)
    card = dict(cfg.get("card") if isinstance(cfg.get("card"), dict) else {})
    if "points" not in card or "training_spread_m" not in card:
        data = ((cfg.get("metadata") or {}).get("train_config") or {}).get("data") or {}
        kind = data.get("cloud", "full") if data.get("cloud") in _TRAINING_POINTS else "full"
        card.setdefault("points", int(data.get("num_points") or _TRAINING_POINTS[kind]))
        card.setdefault("training_spread_m", list(TRAINING_SPREAD[kind]))
    return card


class GraspGenerator:
    """A trained grasp model behind checked, numpy-in/numpy-out calls.

    Args:
        model: the model (its device and dtype are used): :class:`~equigrasp.EquiGraspFlow`
            or a baseline of :mod:`equigrasp.baselines` (see the module docstring).
        num_points: points given to the model (default: its training count, from the
            model's card or training config; 1024 without either). ``0`` uses the distinct
            points of a cloud as they are (at most ``MAX_MODEL_POINTS``).
        spread_range: ``(lo, hi)`` largest principal standard deviations (m) of the training
            clouds (default: the card's, else the built-in benchmark's).
        name: shown in messages.
        card: the model's card (``config.json``'s ``card``), kept for reference.
        evaluator: a :class:`~equigrasp.core.evaluator.GraspEvaluator` trained on this
            model's grasps, for ``predict``'s ``rank`` (``from_pretrained`` loads the one
            beside the model, if any).
    """

    def __init__(
        self,
        model: Any,
        *,
        num_points: int | None = None,
        spread_range: tuple[float, float] | None = None,
        name: str = "model",
        card: dict[str, Any] | None = None,
        evaluator: Any = None,
    ) -> None:
        self.model = model.eval()
        self.evaluator = None if evaluator is None else evaluator.eval()
        self.card = dict(card or {})
        self.name = name
        if num_points is None:
            num_points = int(self.card.get("points", _TRAINING_POINTS["full"]))
        if isinstance(num_points, bool) or not isinstance(num_points, (int, np.integer)):
            raise ValueError(f"num_points must be an integer, got {num_points!r}")
        if not 0 <= num_points <= MAX_MODEL_POINTS:
            raise ValueError(
                f"num_points must be in [1, {MAX_MODEL_POINTS}] (0 = as is), got {num_points}"
            )
        self.num_points = int(num_points)
        if spread_range is None:
            card_range = self.card.get("training_spread_m")
            spread_range = tuple(card_range) if card_range else TRAINING_SPREAD["full"]
        lo, hi = (float(v) for v in spread_range)
        if not (0.0 < lo < hi and math.isfinite(hi)):
            raise ValueError(f"spread_range must be 0 < lo < hi, got {spread_range!r}")
        self.spread_range = (lo, hi)
        #: ``"graspnet"`` or ``"se3dif"`` for a baseline, ``None`` for EquiGraspFlow.
        self.baseline = baseline_type(model)
        self.min_points = min_model_points(model)
        if 0 < self.num_points < self.min_points:
            raise ValueError(
                f"num_points must be at least {self.min_points} for {name} (or 0 = as is), "
                f"got {self.num_points}"
            )

    @classmethod
    def from_pretrained(
        cls,
        name: str | Path = "full",
        device: str = "cpu",
        dtype: Any = None,
        *,
        num_points: int | None = None,
    ) -> GraspGenerator:
        """A shipped model by name (``full``, ``partial``, ...; see :mod:`equigrasp.pretrained`)
        or a model folder (``save_pretrained`` of EquiGraspFlow or of a baseline), on
        ``device`` (``"cpu"``, ``"cuda"``, ``"cuda:1"``, ``"mps"`` or ``"auto"``) in ``dtype``
        (default ``torch.float32``).

        The training point count and cloud spread come from :func:`training_card`.
        """
        import torch

        from equigrasp.baselines import load_model
        from equigrasp.config import check_device
        from equigrasp.pretrained import resolve_model

        check_device(device, "device")
        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        dtype = torch.float32 if dtype is None else dtype
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype!r}")
        from equigrasp.core.evaluator import GraspEvaluator, has_evaluator

        model_dir = resolve_model(name)
        model = load_model(model_dir, device=device, dtype=dtype)
        evaluator = GraspEvaluator.from_pretrained(model_dir) if has_evaluator(model_dir) else None
        return cls(
            model,
            num_points=num_points,
            name=str(name),
            card=training_card(model_dir),
            evaluator=evaluator,
        )

    # ------------------------------------------------------------------ input
    def prepare(self, points: Any, *, allow_out_of_range: bool = False) -> PreparedCloud:
        """The checked, down-sampled cloud the model would be given (see
        :func:`~equigrasp.data.pointcloud.prepare_cloud`; down-sampling seed 0)."""
        return prepare_cloud(
            points,
            self.num_points,
            min_points=self.min_points,
            spread_range=self.spread_range,
            allow_out_of_range=allow_out_of_range,
            seed=0,
        )

    # ------------------------------------------------------------------ grasps
    def predict(
        self,
        points: Any,
        num_grasps: int = 100,
        *,
        seed: int | None = None,
        guidance: float | None = None,
        steps: int | None = None,
        solver: str | None = None,
        filter_collisions: bool = True,
        table_plane: Any = None,
        collision_margin: float = COLLISION_MARGIN,
        max_draws: int = 4,
        keep_invalid: bool = False,
        pregrasp_distance: float = PREGRASP_DISTANCE,
        allow_out_of_range: bool = False,
        density_floor: float | None = DENSITY_FLOOR,
        rank: int | None = None,
        min_score: float | str | None = "auto",
        refine: int | str | None = "auto",
        palm_spacings: float | None = PALM_SPACINGS,
    ) -> Grasps:
        """Grasps for one cloud ``points (N, 3)`` (numpy or torch, metres).

        Args:
            num_grasps: grasps to return, 1 to ``MAX_GRASPS``. With a filter on (the
                default) the model draws again with other seeds until that many pass, at
                most ``max_draws`` draws; fewer come back, with a warning, when they do not.
                Any non-finite or far-off grasp (TCP more than ``FAR_TCP_DISTANCE`` from
                every cloud point) is dropped with a warning.
            seed: seed of the model's random draws (EquiGraspFlow's and SE(3)-DiF's prior
                samples, GraspNet's latents; ``None``: torch's global generator).
            guidance: classifier-free guidance weight (default 2.0). EquiGraspFlow only,
                like ``steps`` and ``solver``: a baseline refuses them (leave them ``None``).
            steps: ODE steps (default 12: as good as 20 at 0.6x the work, docs/speed.md).
            solver: ``"rkmk4"`` (default) or ``"euler"``.
            filter_collisions: drop grasps whose open hand (palm and fingers, the boxes of
                ``equigrasp.gripper`` grown by ``collision_margin``, m; default 3 mm)
                contains cloud points (docs/notes/collision_filter.md: on whole clouds and
                on partial views it removes nearly all initial collisions at the same EMD).
                ``False``: the model's own draw, as in the paper's evaluation.
            table_plane: ``(a, b, c, d)`` of the table ``a x + b y + c z + d = 0`` with the
                normal towards the object: drop grasps with a hand-box corner below it.
            max_draws: draws at most, 1 to 100, to fill ``num_grasps`` through the filters.
                The first draw is the unfiltered one of ``seed`` (``num_grasps`` grasps, or
                ``DENSITY_DRAW`` if more, with the density floor); a
                later draw ``d`` samples the shortfall at the pass rate so far, plus a
                quarter (at most ``4 * num_grasps``), with a seed derived from
                ``(seed, d)``; its non-finite or far-off grasps are dropped, never refused.
                An EquiGraspFlow model encodes the cloud once for all draws.
            keep_invalid: one draw, returned whole (its first ``num_grasps`` when the
                density floor drew more), the grasps that fail a filter marked (see
                ``Grasps.valid``).
            pregrasp_distance: back-off (m) of the pre-grasp poses along -z.
            allow_out_of_range: warn instead of refusing a cloud far outside the training
                clouds' size.
            density_floor: also drop grasps whose density among all drawn grasps is below
                this share (0-1] of their median (:func:`~equigrasp.gripper.relative_density`;
                ``Grasps.density``): the isolated draws, which slip and drop far more often
                (default 0.22: on real objects +1.5 points at the same EMD,
                docs/notes/grasp_density.md; ``None``: off). The densities are taken over
                all draws again after each one, so a grasp of the first draw that passed
                may fail later, and the other way round. Part of the collision filter
                (``filter_collisions=False`` is the model's own draw). The first draw then
                holds at least ``DENSITY_DRAW`` grasps, so that the density is estimated
                from enough.
            rank: fill ``rank * num_grasps`` grasps (2-10) through the filters and return
                the ``num_grasps`` of them that the grasp evaluator scores most likely to
                hold, in draw order, with their ``score``; needs the filter and an
                evaluator (the shipped ``partial`` and ``full`` models have one). ``rank=3``
                held 3.5 points more on real objects' partial views, and took ``full``
                from 93.0% to 97.8% on v4's test split, at a wider spread (EMD +0.09 to
                +0.19; docs/notes/grasp_evaluator.md). ``None``: no ranking.
            min_score: a grasp passes only if the grasp evaluator also gives it at least
                this success probability (0-1), the model drawing again as for the other
                filters; if too few pass after ``max_draws``, the best-scored of those
                failing only this test fill in. Needs the filter and an evaluator; not
                with ``rank``. ``"auto"`` (default): the evaluator's own ``min_score``
                (0.9 for the shipped ``full``, chosen on v4's val objects: refined there,
                92.5% to 95.2% at an EMD 0.03 higher; docs/notes/grasp_evaluator.md) where the
                filter is on and the grasps are neither ranked nor ``keep_invalid``, else
                none. ``None``: no such test.
            refine: move each returned grasp uphill on the grasp evaluator's score, this many
                steps (1-20) of 1 mm and 1 degree in the grasp's own frame, keeping the best
                scored pose of each, with ``score``; a moved grasp whose hand then fails a
                filter keeps its drawn pose. Exactly equivariant, and it costs no extra
                draws. ``"auto"`` (default): ``REFINE_STEPS`` (4) where the model has an
                evaluator (the shipped ``full`` and ``partial``), the collision filter is on
                and the grasps are neither ranked nor ``keep_invalid``, else none: on v4's
                test split it takes ``full`` from 92.4% to 94.9% at an EMD 0.007 higher;
                after ``rank`` it adds little (docs/notes/grasp_evaluator.md). ``None`` or
                ``0``: no refinement.
            palm_spacings: also drop grasps whose palm is nearer the cloud in front of it
                (:func:`~equigrasp.gripper.palm_gaps`, the palm's footprint grown by
                ``collision_margin``) than this many (0-10) median point spacings of the
                filter's cloud (:func:`~equigrasp.data.pointcloud.point_spacing`;
                ``Grasps.palm_clearance`` says how far that was). A sparse cloud shows an
                object's edges only to within about its spacing, and a hand pushed deep
                onto a thin edge (a laptop's lid) meets it with the palm: on v4's test
                laptops these are most of the collisions left. Where the spacing is under
                the margin over this (a dense cloud; a cup at 1024 points) it changes
                nothing (default 1.0, docs/notes/palm_clearance.md). Part of the collision
                filter: none with ``filter_collisions=False``. ``None``: no such test.

        Raises:
            ValueError: bad arguments or a cloud that fails the checks (one line each);
                :class:`GraspGenerationError` when fewer than half of the grasps are finite
                and near the cloud.
        """
        import torch

        from equigrasp.core.model import EquiGraspFlow

        n = _positive_int(num_grasps, "num_grasps", MAX_GRASPS)
        options = self._sampler_options(guidance=guidance, steps=steps, solver=solver)
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
            raise ValueError(f"seed must be an integer or None, got {seed!r}")
        if not (isinstance(pregrasp_distance, (int, float)) and 0.0 <= pregrasp_distance < 10):
            raise ValueError(f"pregrasp_distance must be in [0, 10) m, got {pregrasp_distance!r}")
        if not (isinstance(collision_margin, (int, float)) and abs(collision_margin) < 0.05):
            raise ValueError(
                f"collision_margin must be in (-0.05, 0.05) m, got {collision_margin!r}"
            )

        filtering = bool(filter_collisions) or table_plane is not None
        draws = _positive_int(max_draws, "max_draws", 100)
        if density_floor is not None and (
            isinstance(density_floor, bool)
            or not isinstance(density_floor, (int, float, np.integer, np.floating))
            or not 0.0 < density_floor <= 1.0
        ):
            raise ValueError(
                f"density_floor must be a share in (0, 1] or None, got {density_floor!r}"
            )
        floor = float(density_floor) if density_floor is not None and filter_collisions else None
        if palm_spacings is not None and (
            isinstance(palm_spacings, bool)
            or not isinstance(palm_spacings, (int, float, np.integer, np.floating))
            or not 0.0 <= palm_spacings <= 10.0
        ):
            raise ValueError(f"palm_spacings must be in [0, 10] or None, got {palm_spacings!r}")
        if rank is not None:
            if (
                isinstance(rank, bool)
                or not isinstance(rank, (int, np.integer))
                or not 2 <= rank <= 10
            ):
                raise ValueError(f"rank must be an integer in [2, 10] or None, got {rank!r}")
            rank = int(rank)
            if n * rank > MAX_GRASPS:
                raise ValueError(
                    f"num_grasps x rank must be at most {MAX_GRASPS}, got {n} x {rank}"
                )
            if self.evaluator is None:
                raise ValueError(f"rank needs a grasp evaluator; {self.name} has none")
            if not filter_collisions or keep_invalid:
                raise ValueError("rank ranks the filtered grasps: it needs filter_collisions")
        if min_score == "auto":
            auto = self.evaluator is not None and bool(filter_collisions) and not keep_invalid
            min_score = self.evaluator.config.min_score if auto and rank is None else None
        elif min_score is not None:
            if (
                isinstance(min_score, bool)
                or not isinstance(min_score, (int, float, np.integer, np.floating))
                or not 0.0 <= min_score <= 1.0
            ):
                raise ValueError(f"min_score must be in [0, 1] or None, got {min_score!r}")
            min_score = float(min_score)
            if self.evaluator is None:
                raise ValueError(f"min_score needs a grasp evaluator; {self.name} has none")
            if not filter_collisions or keep_invalid:
                raise ValueError("min_score is a filter: it needs filter_collisions")
            if rank is not None:
                raise ValueError("min_score and rank both select by the evaluator: pass one")
        if refine == "auto":  # not after ranking: on v4's val objects it adds nothing there
            auto = self.evaluator is not None and bool(filter_collisions) and not keep_invalid
            refine = REFINE_STEPS if auto and rank is None else None
        elif refine is not None:
            if (
                isinstance(refine, bool)
                or not isinstance(refine, (int, np.integer))
                or not 0 <= refine <= 20
            ):
                raise ValueError(
                    f"refine must be an integer in [0, 20], 'auto' or None, got {refine!r}"
                )
            refine = int(refine) or None
            if refine and self.evaluator is None:
                raise ValueError(f"refine needs a grasp evaluator; {self.name} has none")
            if refine and keep_invalid:
                raise ValueError("refine moves the returned grasps: not with keep_invalid")
        target = n * (rank or 1)  # grasps to fill through the filters
        if keep_invalid or not filtering:
            draws = 1
        cloud = self.prepare(points, allow_out_of_range=allow_out_of_range)
        plane = None if table_plane is None else _check_plane(table_plane, cloud.dense)
        clear = None  # the palm's clearance (m)
        if palm_spacings is not None and filter_collisions:
            clear = float(palm_spacings) * point_spacing(cloud.dense)

        ref = next(self.model.parameters())
        centre = cloud.points.mean(axis=0)  # centred in float64: far-away frames stay exact
        pts = torch.as_tensor(cloud.points - centre, dtype=ref.dtype, device=ref.device)
        drawn: list[np.ndarray] = []
        marks: list[tuple[np.ndarray, np.ndarray | None, np.ndarray | None]] = []
        probs: list[np.ndarray] = []  # with min_score: the evaluator's, 0 where a filter fails
        passed = total = 0
        density: np.ndarray | None = None
        size = target if floor is None else max(target, DENSITY_DRAW)
        code: dict[str, Any] = {}
        if draws > 1 and isinstance(self.model, EquiGraspFlow):  # one encoder pass for all
            with torch.no_grad():
                code["code"] = self.model.encode(pts)

        def filters(poses: np.ndarray) -> tuple[np.ndarray, Any, Any]:
            """``(valid, hits, clearance)`` of ``poses`` under the filters asked for."""
            valid = np.ones(len(poses), dtype=bool)
            hits = clearance = None
            if filter_collisions:
                hits = points_in_gripper(
                    cloud.dense, poses, margin=float(collision_margin), chunk=16
                )
                valid &= hits == 0
                if clear is not None:
                    gap = palm_gaps(cloud.dense, poses, margin=float(collision_margin), chunk=16)
                    valid &= gap >= clear
            if plane is not None:
                clearance = _table_clearance(poses, plane)
                valid &= clearance >= 0.0
            return valid, hits, clearance

        for d in range(draws):
            gen = None
            if seed is not None:
                gen = torch.Generator(device=ref.device)
                gen.manual_seed(_draw_seed(int(seed), d))
            out = self.model.sample(pts, size, generator=gen, **options, **code)
            poses = out.detach().to("cpu", torch.float64).numpy().copy()
            poses[:, :3, 3] += centre
            poses = self._check_output(poses, cloud, size, refuse=d == 0)
            valid, hits, clearance = filters(poses)
            drawn.append(poses)
            marks.append((valid, hits, clearance))
            if min_score is not None:  # scored where the other filters may pass them
                logit = np.full(len(poses), -np.inf)
                if valid.any():
                    logit[valid] = self._score(cloud.points, poses[valid], centre)
                probs.append(expit(logit))
            total += len(valid)
            ok = np.concatenate([m[0] for m in marks])
            if floor is not None:  # the density among all drawn so far, earlier draws' again too
                density = relative_density(np.concatenate(drawn))
                ok &= density >= floor
            if min_score is not None:
                ok &= np.concatenate(probs) >= min_score
            passed = int(ok.sum())
            if passed >= target:
                break
            size = min(MAX_GRASPS, next_draw_size(target, passed, total))
        poses = np.concatenate(drawn)
        score = None
        valid = np.concatenate([m[0] for m in marks])
        if density is not None:  # the floor's, over the pool as it is now
            valid &= density >= floor
        hits = None if marks[0][1] is None else np.concatenate([m[1] for m in marks])
        clearance = None if marks[0][2] is None else np.concatenate([m[2] for m in marks])
        if keep_invalid:  # the first n of the draw (the density floor's draw holds more)
            keep = np.arange(min(n, len(poses)))
        else:
            keep = np.flatnonzero(valid)[:target]
            if min_score is not None:  # those scored enough in draw order, then the best others
                prob = np.concatenate(probs)
                high = np.flatnonzero(valid & (prob >= min_score))
                low = np.flatnonzero(valid & (prob < min_score))
                low = low[np.argsort(-prob[low], kind="stable")]
                keep = np.concatenate([high, low])[:target]
                score = prob[keep]
            if rank is not None and len(keep):
                logit = self._score(cloud.points, poses[keep], centre)
                best = np.sort(np.argsort(-logit, kind="stable")[:n])
                keep, score = keep[best], expit(logit[best])
            if filtering and len(keep) < n:
                warnings.warn(
                    f"{self.name}: only {len(keep)} of {n} grasps pass the filters after "
                    f"{len(drawn)} draw{'s' * (len(drawn) > 1)} (raise max_draws; "
                    "keep_invalid=True returns one whole draw, the failing grasps marked)",
                    RuntimeWarning,
                    stacklevel=2,
                )
        poses, valid = poses[keep], valid[keep]
        density = None if density is None else density[keep]
        hits = None if hits is None else hits[keep]
        clearance = None if clearance is None else clearance[keep]
        if refine is not None and len(poses):
            moved, logit = self._refine(cloud.points, poses, centre, refine)
            ok, new_hits, new_clearance = filters(moved)
            if hits is not None:
                hits = np.where(ok, new_hits, hits)
            if clearance is not None:
                clearance = np.where(ok, new_clearance, clearance)
            poses = np.where(ok[:, None, None], moved, poses)
            if not ok.all():  # the kept drawn poses keep their own scores
                logit[~ok] = self._score(cloud.points, poses[~ok], centre)
            score = expit(logit)

        R, quat = _rotations_to_quaternions(poses[:, :3, :3])
        poses[:, :3, :3] = R
        poses[:, 3, :] = (0.0, 0.0, 0.0, 1.0)
        tcp = poses.copy()
        tcp[:, :3, 3] += GRASP_CENTER_Z * poses[:, :3, 2]
        pre = poses.copy()
        pre[:, :3, 3] -= float(pregrasp_distance) * poses[:, :3, 2]
        width, between = _between_fingers(cloud.dense, poses)
        return Grasps(
            poses=poses,
            position=poses[:, :3, 3].copy(),
            quaternion=quat,
            tcp=tcp,
            pregrasp=pre,
            width=width,
            points_between=between,
            collision_points=hits,
            table_clearance=clearance,
            valid=valid,
            pregrasp_distance=float(pregrasp_distance),
            points=cloud.points,
            requested=n,
            draws=len(drawn),
            density=density,
            score=score,
            refine_steps=refine or 0,
            min_score=min_score,
            palm_clearance=clear,
        )

    def _score(self, points: np.ndarray, poses: np.ndarray, centre: np.ndarray) -> np.ndarray:
        """The evaluator's logits ``(G,)`` of ``poses (G, 4, 4)`` on ``points (n, 3)``, both
        moved by ``-centre`` first (float32 keeps its digits near the origin)."""
        import torch

        moved = poses.copy()
        moved[:, :3, 3] -= centre
        with torch.no_grad():
            logit = self.evaluator.score(
                torch.as_tensor(points - centre, dtype=torch.float32),
                torch.as_tensor(moved, dtype=torch.float32),
            )
        return logit.double().cpu().numpy()

    def _refine(
        self, points: np.ndarray, poses: np.ndarray, centre: np.ndarray, steps: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """``poses (G, 4, 4)`` refined ``steps`` steps on the evaluator's score
        (:meth:`~equigrasp.core.evaluator.GraspEvaluator.refine`) and their logits ``(G,)``,
        the poses kept in float64 and moved by ``-centre`` while scored."""
        import torch

        moved = poses.copy()
        moved[:, :3, 3] -= centre
        new, logit = self.evaluator.refine(
            torch.as_tensor(points - centre, dtype=torch.float32),
            torch.as_tensor(moved, dtype=torch.float64),
            steps=steps,
        )
        out = new.cpu().numpy()
        out[:, :3, 3] += centre
        return out, logit.detach().double().cpu().numpy()

    def _sampler_options(self, **given: Any) -> dict[str, Any]:
        """The keywords of ``model.sample`` besides the generator: EquiGraspFlow's ODE options
        (checked, defaults filled in); none for a baseline, which refuses any given one."""
        if self.baseline is not None:
            bad = [k for k, v in given.items() if v is not None]
            if bad:
                raise ValueError(
                    f"{', '.join(bad)}: EquiGraspFlow's ODE sampler options; {self.name} is a "
                    f"{self.baseline} baseline, which samples with its own sampler (leave "
                    "them None)"
                )
            return {}
        opts = {k: FLOW_DEFAULTS[k] if v is None else v for k, v in given.items()}
        guidance = opts["guidance"]
        if isinstance(guidance, bool) or not isinstance(guidance, (int, float, np.floating)):
            raise ValueError(f"guidance must be a number, got {guidance!r}")
        if not math.isfinite(float(guidance)):
            raise ValueError(f"guidance must be finite, got {guidance}")
        opts["guidance"] = float(guidance)
        opts["steps"] = _positive_int(opts["steps"], "steps", 1000)
        return opts

    def _check_output(
        self, poses: np.ndarray, cloud: PreparedCloud, n: int, refuse: bool = True
    ) -> np.ndarray:
        """Drop non-finite and far-off poses; refuse when fewer than half are left (only
        when ``refuse``: a refill draw of ``predict`` drops them and keeps what passed)."""
        from scipy.spatial import cKDTree

        finite = np.isfinite(poses).all(axis=(1, 2))
        dist = np.full(len(poses), np.inf)
        if finite.any():
            tcp = poses[finite, :3, 3] + GRASP_CENTER_Z * poses[finite, :3, 2]
            dist[finite] = cKDTree(cloud.dense).query(tcp)[0]
        good = dist <= FAR_TCP_DISTANCE
        if good.all():
            return poses
        bad_nan, bad_far = int((~finite).sum()), int((finite & ~good).sum())
        parts = [f"{bad_nan} non-finite"] if bad_nan else []
        if bad_far:
            parts.append(
                f"{bad_far} far-off (TCP more than {FAR_TCP_DISTANCE} m from every cloud point)"
            )
        what = " and ".join(parts) + f" of {n} grasps"
        if refuse and good.sum() * 2 < n:
            raise GraspGenerationError(
                f"{self.name}: the model gave {what} for this cloud (spread "
                f"{cloud.spread[0]:.3g} m, {cloud.distinct_points} distinct points): it is "
                "probably unlike the training clouds (a whole scene, wrong units, or another "
                "kind of view: full clouds for 'full', one camera view for 'partial')"
            )
        warnings.warn(f"{self.name}: dropped {what}", RuntimeWarning, stacklevel=3)
        return poses[good]
