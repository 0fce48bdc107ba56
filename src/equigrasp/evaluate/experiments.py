"""The paper's evaluation experiments (EquiGraspFlow, CoRL 2024, Sec. 5) on a trained model.

The model is EquiGraspFlow or a baseline (:mod:`equigrasp.baselines`); the ODE options of
:class:`EvalSettings` (``guidance``, ``steps``, ``solver``) reach EquiGraspFlow only, the
baselines sample with their own samplers.

- :func:`run_average`: per-category EMD and simulated success over Super-Fibonacci rotations
  (Table 1; with ``cloud="partial"`` and views, Table 5).
- :func:`run_consistency`: 10 rotations with the random draws fixed (the prior samples,
  rotated with the object, and the sampler's own noise; GraspNet: the same latents), mean
  and std over rotations averaged over objects (Fig. 5; guidance 2.5), plus the
  2/4/6/8-rotation study (Fig. 9).
- :func:`run_timing`: 100 grasps from a 1024-point cloud (Table 4).

Aggregation: a value is averaged over an object's rotations (and views), then over the
objects of a category. EMD uses :func:`equigrasp.metrics.emd` with the object name
as the ground-truth subsampling seed, so every rotation of an object compares against the
same ground-truth subset (rotated).
"""

from __future__ import annotations

import inspect
import platform
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from scipy.special import expit

from equigrasp.metrics import emd

__all__ = [
    "PAPER",
    "EvalSettings",
    "is_flow_model",
    "run_average",
    "run_consistency",
    "run_timing",
    "sampler_options",
    "summarise",
]

CATEGORY_ORDER = ("laptop", "mug", "bowl", "pencil")

#: The paper's EquiGraspFlow numbers (its Tables 1 and 5), per category.
PAPER: dict[str, dict[str, dict[str, float]]] = {
    "full_none": {
        "emd": {"laptop": 0.3579, "mug": 0.4804, "bowl": 0.3114, "pencil": 0.2988},
        "success": {"laptop": 99.72, "mug": 90.56, "bowl": 100.00, "pencil": 98.98},
    },
    "full_so3": {
        "emd": {"laptop": 0.5417, "mug": 0.4828, "bowl": 0.3120, "pencil": 0.2872},
        "success": {"laptop": 99.90, "mug": 92.26, "bowl": 100.00, "pencil": 99.71},
    },
    "partial_none": {
        "emd": {"laptop": 0.3564, "mug": 0.4801, "bowl": 0.3204, "pencil": 0.2879},
        "success": {"laptop": 95.86, "mug": 84.91, "bowl": 100.00, "pencil": 99.64},
    },
}
PAPER_TIMING_MS = {"6-DOF GraspNet": 41.08, "PoiNt-SE(3)-Dif": 1666.56, "EquiGraspFlow": 256.76}


@dataclass
class EvalSettings:
    """Sampling and simulation settings of one evaluation.

    Attributes:
        grasps: generated grasps per object-rotation (EMD set size).
        sim_grasps: of those, how many are simulated for the success rate.
        guidance: classifier-free guidance weight beta (EquiGraspFlow; ``None`` where the
            model has no guidance).
        steps / solver: ODE integration (EquiGraspFlow; ``None`` for the baselines).
        sim: run the simulator (else success is not reported).
        seed: base seed of the sampling.
        sim_gravity: ``object`` (gravity turns with the object, as when labelled),
            ``world`` (world -z at the rotated pose) or ``off`` (see ``_sim_outcome``).
        sim_overrides: :class:`~equigrasp.sim.mujoco_sim.SimConfig` fields that differ
            from its defaults (e.g. ``{"timestep": 0.002}``); not ``gravity``, which
            ``sim_gravity`` sets.
        precision: every model's sampling precision, ``full`` (the reference) or ``bf16``
            (its bfloat16 fast path).
        collision_filter: keep only grasps whose open hand (palm and fingers, the boxes of
            :mod:`equigrasp.gripper` grown by ``collision_margin`` m) holds none of the
            input cloud's points, drawing again (up to ``filter_draws`` draws, the first
            one the unfiltered draw of ``grasps``) until ``grasps`` pass; a set still
            short is filled with the drawn grasps holding the fewest points. Uses the cloud
            the model sees (for partial clouds: the seen points), never the unseen surface.
            Draws after the first are sized as ``predict``'s
            (:func:`~equigrasp.gripper.next_draw_size`: the shortfall at the pass rate so
            far, with a quarter to spare, at most 4 times the first).
        fixed_draws: every draw of the filter the size of the first instead (how the
            results that ``benchmarks/evaluate_shipped.sh`` runs with ``--fixed-draws`` were drawn).
        filter_points: the filter also sees this many more points of the same view
            (:meth:`~equigrasp.data.dataset.GraspDataset.extra_points`: for partial clouds a
            denser render from the same camera, as a depth capture holds thousands of points
            where the model takes 512); 0 = the model's cloud only.
        hidden_limit: with ``collision_filter`` on partial clouds, also drop grasps with
            more than this share of the open hand behind the surface the camera saw
            (:func:`~equigrasp.gripper.hidden_hand_share`, from the view's camera
            position); ``None`` = no such test.
        density_floor: with ``collision_filter``, also drop grasps whose density among all
            drawn grasps is below this share of their median
            (:func:`~equigrasp.gripper.relative_density`): the isolated draws, which fail
            more often; ``None`` = no such test.
        rank_pool: with ``collision_filter``, draw ``rank_pool * grasps`` grasps at a time
            and fill that many through the filter, then keep the ``grasps`` of them that
            the model's grasp evaluator (:mod:`equigrasp.core.evaluator`) scores highest, in
            draw order; without an evaluator (a control), the first ``grasps`` passing
            ones of the same pool. ``0`` = no ranking.
        rank_threshold: with ``rank_pool``, keep instead the pool's grasps whose success
            probability is at least this, in draw order, then the best of the others
            (fewer leave the spread of the draw); ``None`` = the highest scored.
        min_score: with ``collision_filter``, a grasp passes only if the grasp evaluator
            also gives it at least this success probability, drawing again as for the other
            tests; a set still short is filled with the best scored of the grasps failing
            only this test (``predict``'s ``min_score``). ``None`` = no such test.
        refine_steps: with ``collision_filter``, move the kept grasps this many steps
            uphill on the grasp evaluator's score
            (:meth:`~equigrasp.core.evaluator.GraspEvaluator.refine`: 1 mm and 1 degree a
            step in the grasp's frame); a moved hand that then holds cloud points keeps the
            drawn pose. ``0`` = no refinement.
        palm_spacings: with ``collision_filter``, a grasp passes only if its palm is also
            at least this many median point spacings of the filter's cloud
            (:func:`~equigrasp.data.pointcloud.point_spacing`) from the cloud in front of
            it (:func:`~equigrasp.gripper.palm_gaps`, the footprint grown by
            ``collision_margin``; ``predict``'s ``palm_spacings``), refined grasps too.
            ``None`` = no such test.
    """

    grasps: int = 100
    sim_grasps: int = 100
    guidance: float | None = 2.0
    steps: int | None = 20
    solver: str | None = "rkmk4"
    sim: bool = True
    seed: int = 0
    sim_gravity: str = "object"
    sim_overrides: dict[str, Any] = field(default_factory=dict)
    precision: str = "full"
    collision_filter: bool = False
    collision_margin: float = 0.0
    filter_draws: int = 4
    filter_points: int = 0
    fixed_draws: bool = False
    hidden_limit: float | None = None
    density_floor: float | None = None
    rank_pool: int = 0
    rank_threshold: float | None = None
    min_score: float | None = None
    refine_steps: int = 0
    palm_spacings: float | None = None

    def sim_config(self) -> Any:
        """The simulator's :class:`~equigrasp.sim.mujoco_sim.SimConfig` for these settings."""
        return _sim_config(self.sim_gravity, self.sim_overrides)


def _ordered(cats: Sequence[str]) -> list[str]:
    known = [c for c in CATEGORY_ORDER if c in cats]
    return known + sorted(c for c in set(cats) if c not in CATEGORY_ORDER)


def is_flow_model(model: Any) -> bool:
    """Whether ``model`` is EquiGraspFlow (ODE sampler with guidance), not a baseline."""
    from equigrasp.core.model import EquiGraspFlow

    return isinstance(model, EquiGraspFlow)


def sampler_options(model: Any, settings: EvalSettings) -> dict[str, Any]:
    """The keyword arguments of ``model.sample`` from ``settings``: the precision (every
    model), EquiGraspFlow's ODE options (steps, guidance, solver; the baselines use their
    own samplers)."""
    options: dict[str, Any] = {"precision": settings.precision}
    if is_flow_model(model):
        options.update(steps=settings.steps, guidance=settings.guidance, solver=settings.solver)
    return options


def _generator(model: Any, *key: int) -> torch.Generator:
    ref = next(model.parameters())
    g = torch.Generator(device=ref.device)
    g.manual_seed(int(np.random.SeedSequence([int(k) for k in key]).generate_state(1)[0]))
    return g


SIM_GRAVITY = ("object", "world", "off")


def _sim_config(gravity: str = "object", overrides: dict[str, Any] | None = None) -> Any:
    """The :class:`~equigrasp.sim.mujoco_sim.SimConfig` of a gravity mode and overrides."""
    import dataclasses

    from equigrasp.sim.mujoco_sim import SimConfig

    if gravity not in SIM_GRAVITY:
        raise ValueError(f"unknown sim gravity mode {gravity!r}; expected one of {SIM_GRAVITY}")
    overrides = dict(overrides or {})
    if "gravity" in overrides:
        raise ValueError("set gravity with the sim gravity mode (--sim-gravity), not an override")
    cfg = dataclasses.replace(SimConfig(gravity=gravity != "off"), **overrides)
    cfg.validate()
    return cfg


def _sim_outcome(
    record: Any,
    pose: np.ndarray,
    grasps: np.ndarray,
    gravity: str = "object",
    overrides: dict[str, Any] | None = None,
) -> tuple[float, dict[str, int]]:
    """``(success fraction, {failure reason: count})`` of ``grasps (n, 4, 4)`` (item frame)
    on ``record`` moved by ``pose``; the reasons are the simulator's failure reasons
    (``initial_collision``, ``empty``, ``slipped``, ``dropped``).

    ``gravity``: ``"object"`` = gravity turns with the object (the labelling conditions:
    simulated in the object's own frame, grasps mapped back by ``pose^-1``); ``"world"`` =
    the object at the rotated pose under world -z gravity; ``"off"`` = no gravity (the
    SE(3)-invariant test). ``overrides``: other simulator settings (``EvalSettings``).
    """
    from equigrasp.sim.mujoco_sim import as_sim_object, evaluate_grasps

    cfg = _sim_config(gravity, overrides)
    parts = record.meta.get("parts")
    obj = as_sim_object(list(parts) if parts is not None else record.mesh)
    if gravity == "object":
        res = evaluate_grasps(obj, np.linalg.inv(pose)[None] @ grasps, cfg)
    else:
        res = evaluate_grasps(obj.transformed(pose), grasps, cfg)
    failures = {r: n for r, n in res.counts().items() if r != "success"}
    return float(np.mean(res.success)), failures


def summarise(rows: list[dict[str, Any]], keys: Sequence[str] = ("emd", "success")) -> dict:
    """Per-object means over rotations/views, then per-category means (and std over objects).

    Returns ``{"per_category": {cat: {key: mean, key_std_objects: std, "objects": n}},
    "mean": {key: mean over categories}, "per_object": [...]}``; a per-object entry has
    ``"failures"`` (simulated grasps per failure reason, summed over its rows) when its rows
    have them.
    """
    per_obj: dict[tuple[str, str], dict[str, list[float]]] = {}
    fails: dict[tuple[str, str], dict[str, int]] = {}
    for r in rows:
        d = per_obj.setdefault((r["category"], r["name"]), {k: [] for k in keys})
        for k in keys:
            if r.get(k) is not None:
                d[k].append(float(r[k]))
        if r.get("failures"):
            f = fails.setdefault((r["category"], r["name"]), {})
            for reason, n in r["failures"].items():
                f[reason] = f.get(reason, 0) + int(n)
    objects = [
        {
            "category": c,
            "name": n,
            **{k: (float(np.mean(v)) if v else None) for k, v in d.items()},
            **({"failures": fails[(c, n)]} if (c, n) in fails else {}),
        }
        for (c, n), d in per_obj.items()
    ]
    cats: dict[str, Any] = {}
    for c in _ordered([o["category"] for o in objects]):
        objs = [o for o in objects if o["category"] == c]
        entry: dict[str, Any] = {"objects": len(objs)}
        for k in keys:
            vals = [o[k] for o in objs if o[k] is not None]
            entry[k] = float(np.mean(vals)) if vals else None
            entry[f"{k}_std_objects"] = float(np.std(vals)) if vals else None
        cats[c] = entry
    mean = {
        k: (
            float(np.mean([e[k] for e in cats.values() if e[k] is not None]))
            if any(e[k] is not None for e in cats.values())
            else None
        )
        for k in keys
    }
    return {"per_category": cats, "mean": mean, "per_object": objects}


def _draw(
    model: Any,
    points: torch.Tensor,
    settings: EvalSettings,
    index: int,
    extra: np.ndarray | None = None,
    camera: np.ndarray | None = None,
    evaluator: Any = None,
) -> tuple[np.ndarray, dict[str, float] | None]:
    """``settings.grasps`` generated grasps ``(n, 4, 4)`` (float64) for ``points (N, 3)``,
    through the collision filter when ``settings.collision_filter`` (see
    :class:`EvalSettings`; it checks ``points`` and ``extra (M, 3)`` if given, and with
    ``settings.hidden_limit`` the hand's hidden share from ``camera (3,)``), with
    ``{"filter_pass": % of drawn grasps passing, "filter_draws": draws made, "filter_short":
    grasps filled in from failing ones}``; else ``None``. With ``settings.density_floor``
    a grasp passes only if it is also dense enough among all grasps drawn so far; with
    ``settings.rank_pool``, the pool is ranked by ``evaluator`` (a
    :class:`~equigrasp.core.evaluator.GraspEvaluator`; ``None``: the pool's first
    passing grasps); with ``settings.refine_steps`` the kept grasps are refined on it
    (``info["refine_moved"]``: % of them moved)."""
    from equigrasp.data.pointcloud import point_spacing
    from equigrasp.gripper import (
        hidden_hand_share,
        next_draw_size,
        palm_gaps,
        points_in_gripper,
        relative_density,
    )

    ref = next(model.parameters())

    # the grasps to fill through the filter (run_average allows rank_pool only with it)
    pool = settings.grasps * max(1, int(settings.rank_pool))

    def sample(key: tuple[int, ...], size: int) -> np.ndarray:
        out = model.sample(
            points.to(ref.device),
            size,
            generator=_generator(model, settings.seed, index, *key),
            **sampler_options(model, settings),
        )
        return out.double().cpu().numpy()

    if not settings.collision_filter:
        return sample((11,), pool), None
    n = settings.grasps
    cloud = points.double().cpu().numpy()
    if extra is not None:
        cloud = np.concatenate([cloud, np.asarray(extra, dtype=np.float64)])
    drawn: list[np.ndarray] = []
    hits: list[np.ndarray] = []
    probs: list[np.ndarray] = []  # with min_score: the evaluator's, 0 where the hand hits
    floor = settings.min_score
    margin = float(settings.collision_margin)
    clear = None
    if settings.palm_spacings is not None:
        clear = float(settings.palm_spacings) * point_spacing(cloud)

    def blocked(poses: np.ndarray) -> np.ndarray:
        """Cloud points in each hand's boxes, plus one if its palm is too near the cloud."""
        hit = points_in_gripper(cloud, poses, margin=margin)
        if clear is not None:
            hit = hit + (palm_gaps(cloud, poses, margin=margin) < clear)
        return hit

    size = pool
    for d in range(max(1, int(settings.filter_draws))):
        gen = sample((11,) if d == 0 else (11, d), size)  # the first is the unfiltered one
        drawn.append(gen)
        hit = blocked(gen)
        if settings.hidden_limit is not None:
            if camera is None:
                raise ValueError("hidden_limit needs the camera position of a partial view")
            # fill-ins rank a hand hidden past the limit (possibly blocked) before one that
            # holds seen points (blocked), and these by their count
            hidden = hidden_hand_share(cloud, camera, gen) > float(settings.hidden_limit)
            hit = 2 * hit + hidden
        hits.append(hit)
        if floor is not None:
            logit = np.full(len(gen), -np.inf)
            if (hit == 0).any():
                logit[hit == 0] = evaluator.score(points, torch.as_tensor(gen[hit == 0])).cpu()
            probs.append(expit(logit))
        G, H = np.concatenate(drawn), np.concatenate(hits)
        sparse = np.zeros(len(G), dtype=bool)
        if settings.density_floor is not None:  # over all drawn so far
            sparse = relative_density(G) < float(settings.density_floor)
        low = np.zeros(len(G), dtype=bool)
        if floor is not None:
            low = np.concatenate(probs) < float(floor)
        passed = int(((H == 0) & ~sparse & ~low).sum())
        if passed >= pool:
            break
        if not settings.fixed_draws:
            size = next_draw_size(pool, passed, len(G))
    # passing grasps first, in draw order; then those failing only min_score, best first;
    # the rest by their hits, the sparse last of those
    prob = np.concatenate(probs) if floor is not None else np.zeros(len(G))
    fill = np.where((H == 0) & ~sparse & low, -prob, 0.0)
    order = np.lexsort((np.arange(len(G)), fill, low, sparse, H))
    info = {
        "filter_pass": 100.0 * passed / len(H),
        "filter_draws": float(len(drawn)),
        "filter_short": float(max(0, n - passed)),
    }
    if settings.rank_pool and evaluator is not None and passed > 0:
        first = order[: min(passed, pool)]
        score = evaluator.score(points, torch.as_tensor(G[first])).cpu().numpy()
        if settings.rank_threshold is None:
            best = first[np.sort(np.argsort(-score, kind="stable")[:n])]
        else:
            good = expit(score) >= float(settings.rank_threshold)
            rest = np.flatnonzero(~good)
            best = np.concatenate([first[good], first[rest[np.argsort(-score[rest])]]])
        order = np.concatenate([best, order[passed:]])
    out = G[order[:n]]
    if settings.refine_steps and evaluator is not None and len(out):
        moved, _ = evaluator.refine(points, torch.as_tensor(out), steps=settings.refine_steps)
        moved = moved.double().cpu().numpy()
        # a refined grasp whose hand now fails the filter keeps its drawn pose
        keep = blocked(moved) == 0
        info["refine_moved"] = 100.0 * float(np.mean(keep & np.any(moved != out, axis=(1, 2))))
        out = np.where(keep[:, None, None], moved, out)
    return out, info


def _held_out(gt: np.ndarray, n: int, name: str, index: int) -> np.ndarray:
    """``n`` of ``gt (G, 4, 4)`` outside the EMD's own subset (same ``name`` seed)."""
    from equigrasp.metrics import subsample_indices

    rest = np.setdiff1d(np.arange(len(gt)), subsample_indices(len(gt), n, name))
    if len(rest) == 0:
        raise ValueError(f"{name}: too few ground-truth grasps ({len(gt)}) for a held-out set")
    rng = np.random.default_rng([index, len(gt), n])
    return gt[np.sort(rng.choice(rest, size=min(n, len(rest)), replace=False))]


def run_average(
    model: Any,
    records: Sequence[Any],
    settings: EvalSettings,
    cloud: str = "full",
    num_points: int | None = None,
    rotations: int = 3,
    views: int = 3,
    progress: bool = True,
    oracle: bool = False,
    evaluator: Any = None,
) -> dict[str, Any]:
    """EMD (+ simulated success) over ``rotations`` (x ``views`` for partial clouds).

    ``evaluator``: the :class:`~equigrasp.core.evaluator.GraspEvaluator` that ranks the
    filtered pool when ``settings.rank_pool`` is set (``None`` there: the unranked control)
    and refines the kept grasps when ``settings.refine_steps`` is; with
    ``settings.min_score`` it also scores the drawn grasps.

    ``oracle=True`` replaces the model's samples by ``settings.grasps`` of the object's own
    successful grasps, drawn from those the EMD does not compare against: the floor of the
    EMD at this set size, and the success rate of re-simulating labelled successes (the
    simulator's ceiling). ``model`` is then only used for its dtype/device.
    """
    from tqdm.auto import tqdm

    from equigrasp.data.dataset import GraspDataset

    if settings.hidden_limit is not None and not (settings.collision_filter and cloud == "partial"):
        raise ValueError("hidden_limit is part of the collision filter on partial clouds")
    floor = settings.density_floor
    if floor is not None and not (settings.collision_filter and 0.0 < floor <= 1.0):
        raise ValueError(
            f"density_floor (got {floor!r}) is a share in (0, 1] of the collision filter"
        )
    if settings.rank_pool and not settings.collision_filter:
        raise ValueError("rank_pool ranks the collision filter's grasps: it needs the filter")
    if settings.refine_steps and (not settings.collision_filter or evaluator is None):
        raise ValueError("refine_steps needs the collision filter and a grasp evaluator")
    spacings = settings.palm_spacings
    if spacings is not None and not (settings.collision_filter and 0.0 <= spacings <= 10.0):
        raise ValueError("palm_spacings is part of the collision filter, in [0, 10]")
    if settings.min_score is not None:
        if not (settings.collision_filter and evaluator is not None):
            raise ValueError("min_score needs the collision filter and a grasp evaluator")
        if settings.rank_pool or not 0.0 <= settings.min_score <= 1.0:
            raise ValueError("min_score is a probability in [0, 1], not with rank_pool")
    ref = next(model.parameters())
    ds = GraspDataset(
        list(records),
        "test",
        cloud=cloud,
        num_points=num_points,
        num_rotations=rotations,
        num_views=views,
        seed=settings.seed,
        dtype=ref.dtype,
    )
    rows = []
    for i in tqdm(range(len(ds)), desc=f"evaluate {cloud}", disable=not progress):
        item = ds[i]
        rec = ds.records[item["object_index"]]
        info = None
        if oracle:
            gen = _held_out(item["grasps"].double().numpy(), settings.grasps, item["name"], i)
        else:
            extra = (
                ds.extra_points(i, settings.filter_points)
                if settings.collision_filter and settings.filter_points > 0
                else None
            )
            camera = ds.camera(i) if settings.hidden_limit is not None else None
            gen, info = _draw(model, item["points"], settings, i, extra, camera, evaluator)
        row = {
            "name": item["name"],
            "category": item["category"],
            "rotation_index": item["rotation_index"],
            "view_index": item["view_index"],
            "emd": emd(gen, item["grasps"].double(), seed=item["name"]),
            "success": None,
            **(info or {}),
        }
        if settings.sim:
            ok, row["failures"] = _sim_outcome(
                rec,
                item["pose"].double().numpy(),
                gen[: settings.sim_grasps],
                settings.sim_gravity,
                settings.sim_overrides,
            )
            row["success"] = 100.0 * ok
        rows.append(row)
    return {
        "experiment": "partial" if cloud == "partial" else "average",
        "settings": {
            **asdict(settings),
            "sim_timestep": settings.sim_config().timestep,
            "cloud": cloud,
            "rotations": rotations,
            "views": views if cloud == "partial" else 1,
        },
        "rows": rows,
        "summary": summarise(rows, _keys(rows)),
    }


def _keys(rows: list[dict[str, Any]]) -> tuple[str, ...]:
    """The summarised row values: EMD and success, and the filter's pass rate if any."""
    return ("emd", "success") + (("filter_pass",) if any("filter_pass" in r for r in rows) else ())


def _canonical(records: Sequence[Any], num_points: int | None, seed: int, dtype: Any) -> Any:
    from equigrasp.data.dataset import GraspDataset

    return GraspDataset(
        list(records),
        "test",
        cloud="full",
        num_points=num_points,
        num_rotations=0,
        seed=seed,
        dtype=dtype,
    )


def _rotated_runs(
    model: Any,
    record: Any,
    item: dict[str, Any],
    rotations: np.ndarray,
    settings: EvalSettings,
    key: int,
    sim: bool,
) -> list[dict[str, Any]]:
    """Sample with the same random draws for each rotation: the prior samples rotated with
    the object and (SE(3)-DiF's Langevin noise) the same generator seed; GraspNet: the same
    latents ``z``."""
    from equigrasp.core.flow import sample_prior
    from equigrasp.core.lie import to_homogeneous
    from equigrasp.data.dataset import object_pose

    ref = next(model.parameters())
    p0 = item["points"].to(device=ref.device, dtype=ref.dtype)  # canonical (identity) item
    c = np.asarray(record.mesh.centroid, dtype=np.float64)
    kind = _fixed_draws(model)
    fixed: dict[str, Any] = {}
    T0 = None
    if kind == "latent":  # a cVAE: the same latent draw z (n, L) for every rotation
        g = _generator(model, settings.seed, key, 13)
        L = int(model.config.latent_size)
        fixed["latent"] = torch.randn(
            settings.grasps, L, generator=g, device=ref.device, dtype=ref.dtype
        )
    else:
        s = model.config.position_scale
        R0, x0 = sample_prior(
            (settings.grasps,), ref.dtype, ref.device, _generator(model, settings.seed, key, 13)
        )
        T0 = to_homogeneous(R0, x0 / s + p0.mean(0))  # prior around the canonical cloud, metres
    if _shares_graph(model):
        _, fixed["graphs"] = model.encode(p0[None], return_graphs=True)  # one kNN graph
    gt = item["grasps"].double().numpy()
    out = []
    for k, R in enumerate(rotations):
        pose = object_pose(R, c)
        P = torch.as_tensor(pose, dtype=ref.dtype, device=ref.device)
        pts = p0 @ P[:3, :3].T + P[:3, 3]
        if T0 is not None:
            fixed["initial"] = (P @ T0)[None]
        gen = (
            model.sample(
                pts[None],
                settings.grasps,
                # the sampler's own noise (SE(3)-DiF's Langevin steps): the same seed each time
                generator=_generator(model, settings.seed, key, 14),
                **fixed,
                **sampler_options(model, settings),
            )[0]
            .double()
            .cpu()
            .numpy()
        )
        row = {
            "name": record.name,
            "category": record.category,
            "rotation_index": k,
            "emd": emd(gen, pose[None] @ gt, seed=record.name),
            "success": None,
        }
        if sim:
            ok, row["failures"] = _sim_outcome(
                record,
                pose,
                gen[: settings.sim_grasps],
                settings.sim_gravity,
                settings.sim_overrides,
            )
            row["success"] = 100.0 * ok
        out.append(row)
    return out


def _fixed_draws(model: Any) -> str:
    """How ``model.sample`` takes fixed random draws: ``"initial"`` (prior poses) or
    ``"latent"`` (a cVAE's latents)."""
    params = inspect.signature(model.sample).parameters
    if "initial" in params:
        return "initial"
    if "latent" in params:
        return "latent"
    raise ValueError(
        f"{type(model).__name__}.sample takes neither initial= nor latent=: its random draws "
        "cannot be fixed across rotations"
    )


def _shares_graph(model: Any) -> bool:
    """Whether one kNN graph (``model.encode(..., return_graphs=True)``) can be reused by
    ``model.sample(..., graphs=)`` for every rotation of a cloud."""
    return hasattr(model, "encode") and "graphs" in inspect.signature(model.sample).parameters


def _spread_stats(rows: list[dict[str, Any]], key: str) -> dict[str, Any]:
    """Per category: mean over rotations and objects, std over rotations averaged over objects."""
    by: dict[tuple[str, str], list[float]] = {}
    for r in rows:
        if r.get(key) is not None:
            by.setdefault((r["category"], r["name"]), []).append(float(r[key]))
    out: dict[str, Any] = {}
    for c in _ordered([k[0] for k in by]):
        objs = [v for (cc, _), v in by.items() if cc == c]
        out[c] = {
            "mean": float(np.mean([np.mean(v) for v in objs])),
            "std": float(np.mean([np.std(v) for v in objs])),
            "max_std": float(np.max([np.std(v) for v in objs])),
            "objects": len(objs),
        }
    return out


def run_consistency(
    model: Any,
    records: Sequence[Any],
    settings: EvalSettings,
    num_points: int | None = None,
    rotations: int = 10,
    study: Sequence[int] = (2, 4, 6, 8),
    progress: bool = True,
) -> dict[str, Any]:
    """Consistency over ``rotations`` Super-Fibonacci rotations and the rotation-count study."""
    from tqdm.auto import tqdm

    from equigrasp.data.rotations import super_fibonacci_rotations

    ref = next(model.parameters())
    ds = _canonical(records, num_points, settings.seed, ref.dtype)
    rows: list[dict[str, Any]] = []
    study_rows: dict[int, list[dict[str, Any]]] = {int(n): [] for n in study}
    for i in tqdm(range(len(ds)), desc="consistency", disable=not progress):
        item, rec = ds[i], ds.records[i]
        rows += _rotated_runs(
            model, rec, item, super_fibonacci_rotations(rotations), settings, i, settings.sim
        )
        for n in study_rows:
            study_rows[n] += _rotated_runs(
                model, rec, item, super_fibonacci_rotations(n), settings, i, False
            )
    stats = {"emd": _spread_stats(rows, "emd")}
    if settings.sim:
        stats["success"] = _spread_stats(rows, "success")
    return {
        "experiment": "consistency",
        "settings": {
            **asdict(settings),
            "sim_timestep": settings.sim_config().timestep,
            "rotations": rotations,
            "study": list(study_rows),
            "shared_knn_graph": _shares_graph(model),
            "fixed_draws": _fixed_draws(model),
        },
        "rows": rows,
        "stats": stats,
        "study": {str(n): _spread_stats(r, "emd") for n, r in study_rows.items()},
        "max_emd_std": max(v["max_std"] for v in stats["emd"].values()),
    }


def run_timing(
    model: Any,
    points: np.ndarray,
    settings: EvalSettings,
    repeats: int = 5,
    progress: bool = True,
) -> dict[str, Any]:
    """Wall time of ``settings.grasps`` grasps from ``points (N, 3)`` (median of ``repeats``);
    the encoder alone too for models with an ``encode`` method (else ``encoder_ms_median``
    is ``None``)."""
    from tqdm.auto import tqdm

    ref = next(model.parameters())
    pts = torch.as_tensor(points, dtype=ref.dtype, device=ref.device)

    def sync() -> None:
        if ref.device.type == "cuda":
            torch.cuda.synchronize(ref.device)

    encodes = hasattr(model, "encode")
    # EquiGraspFlow's encoder has a bf16 path; SE(3)-DiF's runs in float32 at every precision
    enc_options = {"precision": settings.precision} if is_flow_model(model) else {}

    def once() -> tuple[float | None, float]:
        sync()
        t0 = time.perf_counter()
        if encodes:
            with torch.no_grad():
                model.encode(pts[None], **enc_options)
            sync()
        t1 = time.perf_counter() if encodes else t0
        model.sample(
            pts,
            settings.grasps,
            generator=_generator(model, settings.seed, 17),
            **sampler_options(model, settings),
        )
        sync()
        return (t1 - t0 if encodes else None), time.perf_counter() - t1

    once()  # warm-up (allocations, lazy initialisation)
    enc: list[float] = []
    tot: list[float] = []
    for _ in tqdm(range(repeats), desc="timing", disable=not progress):
        e, t = once()
        if e is not None:
            enc.append(e)
        tot.append(t)
    return {
        "experiment": "timing",
        "settings": {**asdict(settings), "points": len(points), "repeats": repeats},
        "sample_ms_median": 1e3 * float(np.median(tot)),
        "sample_ms_min": 1e3 * float(np.min(tot)),
        "encoder_ms_median": 1e3 * float(np.median(enc)) if enc else None,
        "device": str(ref.device)
        if ref.device.type != "cuda"
        else torch.cuda.get_device_name(ref.device),
        "threads": torch.get_num_threads(),
        "cpu": platform.processor() or platform.machine(),
        "torch": torch.__version__,
        "paper_ms": PAPER_TIMING_MS,
    }
