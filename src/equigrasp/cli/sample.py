"""``equigrasp sample``: grasps for a point cloud from a trained model, with pictures.

Example::

    equigrasp sample --points mug.ply --num 100 --out grasps.npz --html view.html --png view.png
    equigrasp sample --model partial --points capture.npy --key smoothed_object_pc --num 100

The model is ``full`` (the default, for full clouds of the object) unless ``--model`` names
another shipped model (``partial`` for one camera's view) or a model folder: EquiGraspFlow's,
or a baseline's trained with ``equigrasp train`` (``model.type`` graspnet or se3dif), which
writes the same files. ``--guidance``, ``--steps`` and ``--solver`` are EquiGraspFlow's ODE
options (defaults 2.0, 12, rkmk4); a baseline samples with its own sampler and refuses them.
The cloud (``.ply``, ``.pcd``, ``.xyz``/``.txt``, ``.npy``, ``.npz``; metres), or a mesh
(``.stl``, ``.obj``, ``.off``, ``.glb``, ``.gltf``, a ``.ply`` with faces: the model's
point count drawn uniformly by area on its surface, seed 0, as ``equigrasp evaluate``
gives the full-cloud models; never its vertices), goes through
the same checks as ``GraspGenerator.predict`` (equigrasp.inference): an ``(N, 3)`` array as
stored, finite, not degenerate, of an object's size; it is down-sampled to the model's
training point count (``--points-count``; voxel grid, seed 0) and the grasps are returned in
the cloud's own frame. Grasps whose open hand (its boxes grown by ``--collision-margin``,
3 mm) holds a cloud point are dropped, so are grasps whose palm is nearer the cloud in
front of it than ``--palm-spacings`` (1.0) of its median point spacings, and grasps that
few of the model's other draws share (density under ``--density-floor``, 0.22, of the
drawn grasps' median); the model draws again until ``--num`` pass (at most ``--max-draws`` draws);
``--no-filter-collisions`` writes the model's own draw, ``--keep-invalid`` one whole draw
with the failing grasps marked ``valid = false``. ``--rank K`` fills K x ``--num`` through
the filters and keeps the ``--num`` that the model's grasp evaluator scores most likely to
hold (the shipped ``full`` and ``partial`` models have one), written with their ``score``;
unranked, a model with an evaluator drops the grasps it scores under its own ``min_score``
(0.9 for ``full``; ``--min-score P`` to set it, 0 for none) and moves each written grasp 4
steps (1 mm, 1 degree) uphill on that score (``--refine N`` for N steps, 0 for none). A
``.npy`` holding a pickled dict (e.g. a RealSense capture) is only read with ``--key NAME``,
which is the explicit opt-in to unpickling: pass it only for files you trust.

Outputs: ``.npz`` with ``grasps (n, 4, 4)`` (hand poses: origin at the hand base, +z
approach, x closing), ``pregrasps (n, 4, 4)`` (moved back by ``--pregrasp`` metres along the
approach axis), ``tcp (n, 4, 4)`` (the point between the pads), ``position (n, 3)``,
``quaternion_xyzw (n, 4)``, ``width (n,)`` (estimated opening, m), ``valid (n,)``,
``collision_points (n,)`` and ``density (n,)`` (with the filter), ``score (n,)`` (with
ranking or refinement), ``points``
(the cloud given to the model) and ``meta`` (a JSON string: the model, its ``model_type``, the
seed, the ODE options used, ``null`` for a baseline); or ``.json`` with the same as nested
lists.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from equigrasp.pretrained import BASELINES, DEFAULT_MODEL_NAME, PRETRAINED

__all__ = ["add_parser", "pregrasp_poses", "sample_grasps"]


def pregrasp_poses(grasps: np.ndarray, offset: float) -> np.ndarray:
    """``grasps (n, 4, 4)`` moved by ``-offset`` along each gripper's z (approach) axis."""
    g = np.asarray(grasps, dtype=np.float64).copy()
    g[:, :3, 3] -= offset * g[:, :3, 2]
    return g


def sample_grasps(
    model: Any,
    points: np.ndarray,
    num: int = 100,
    guidance: float = 2.0,
    steps: int = 20,
    solver: str = "rkmk4",
    seed: int = 0,
) -> np.ndarray:
    """``num`` grasps ``(num, 4, 4)`` float64 for ``points (N, 3)`` (metres, input frame):
    ``model.sample`` as it is, without the checks of ``GraspGenerator.predict``."""
    import torch

    ref = next(model.parameters())
    g = torch.Generator(device=ref.device)
    g.manual_seed(int(seed))
    pts = torch.as_tensor(points, dtype=ref.dtype, device=ref.device)
    out = model.sample(pts, int(num), steps=steps, guidance=guidance, solver=solver, generator=g)
    return out.double().cpu().numpy()


def _table_plane(text: str | None) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        vals = tuple(float(v) for v in text.replace(",", " ").split())
    except ValueError:
        vals = ()
    if len(vals) != 4 or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"--table-plane must be four numbers A,B,C,D, got {text!r}")
    return vals


def _check_args(args: argparse.Namespace) -> None:
    """One-line errors for bad options, before any file is read or model loaded."""
    from equigrasp.config import check_device
    from equigrasp.data.pointcloud import MAX_MODEL_POINTS
    from equigrasp.inference import MAX_GRASPS

    if not 1 <= args.num <= MAX_GRASPS:
        raise ValueError(
            f"--num must be in [1, {MAX_GRASPS}], got {args.num} (for more, run again with "
            "another --seed)"
        )
    if args.steps is not None and not 1 <= args.steps <= 1000:
        raise ValueError(f"--steps must be in [1, 1000], got {args.steps}")
    if args.guidance is not None and not math.isfinite(args.guidance):
        raise ValueError(f"--guidance must be a finite number, got {args.guidance}")
    if not (math.isfinite(args.pregrasp) and 0 <= args.pregrasp < 10):
        raise ValueError(f"--pregrasp must be in [0, 10) metres, got {args.pregrasp}")
    if args.points_count is not None and not 0 <= args.points_count <= MAX_MODEL_POINTS:
        raise ValueError(
            f"--points-count must be in [1, {MAX_MODEL_POINTS}] (0 = the cloud's points as "
            f"they are, at most {MAX_MODEL_POINTS}), got {args.points_count}"
        )
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads must be a positive integer, got {args.threads}")
    if args.collision_margin is not None:
        if not (math.isfinite(args.collision_margin) and abs(args.collision_margin) < 0.05):
            raise ValueError(
                f"--collision-margin must be in (-0.05, 0.05) metres, got {args.collision_margin}"
            )
        if not args.filter_collisions:
            raise ValueError("--collision-margin has no effect with --no-filter-collisions")
    if not 1 <= args.max_draws <= 100:
        raise ValueError(f"--max-draws must be in [1, 100], got {args.max_draws}")
    floor = args.density_floor
    if floor is not None and not (math.isfinite(floor) and 0.0 <= floor <= 1.0):
        raise ValueError(f"--density-floor must be a share in [0, 1] (0: off), got {floor}")
    if floor and not args.filter_collisions:
        raise ValueError("--density-floor is part of the collision filter: it has no effect "
                         "with --no-filter-collisions")  # fmt: skip
    if args.rank is not None and not 2 <= args.rank <= 10:
        raise ValueError(f"--rank must be an integer in [2, 10], got {args.rank}")
    if args.rank is not None and (not args.filter_collisions or args.keep_invalid):
        raise ValueError("--rank ranks the filtered grasps: it needs the collision filter "
                         "and no --keep-invalid")  # fmt: skip
    low = args.min_score
    if low is not None and not (math.isfinite(low) and 0.0 <= low <= 1.0):
        raise ValueError(f"--min-score must be a probability in [0, 1] (0: off), got {low}")
    if low and (not args.filter_collisions or args.keep_invalid or args.rank is not None):
        raise ValueError("--min-score is a filter: it needs the collision filter, and no "
                         "--keep-invalid or --rank")  # fmt: skip
    spacings = args.palm_spacings
    if spacings is not None and not (math.isfinite(spacings) and 0.0 <= spacings <= 10.0):
        raise ValueError(f"--palm-spacings must be in [0, 10] (0: off), got {spacings}")
    if spacings and not args.filter_collisions:
        raise ValueError("--palm-spacings is part of the collision filter: it has no effect "
                         "with --no-filter-collisions")  # fmt: skip
    if args.refine is not None and not 0 <= args.refine <= 20:
        raise ValueError(f"--refine must be an integer in [0, 20], got {args.refine}")
    if args.refine and args.keep_invalid:
        raise ValueError("--refine moves the written grasps: not with --keep-invalid")
    if args.out and Path(args.out).suffix.lower() not in (".npz", ".json"):
        raise ValueError(f"--out must end in .npz or .json, got {args.out}")
    if args.device is not None:
        check_device(args.device, "--device")
    _table_plane(args.table_plane)
    _check_sampler_args(args)


def _model_kind(model: str) -> str | None:
    """``equigraspflow``, ``graspnet`` or ``se3dif`` of ``--model`` from its ``config.json``
    (``None`` when there is none: loading the model reports that)."""
    from equigrasp.baselines import saved_model_type
    from equigrasp.pretrained import resolve_model

    model_dir = resolve_model(model)
    return saved_model_type(model_dir) if (model_dir / "config.json").is_file() else None


def _check_sampler_args(args: argparse.Namespace) -> None:
    """EquiGraspFlow's ODE options given for a baseline ``--model``: a one-line error."""
    given = [f"--{k}" for k in ("guidance", "steps", "solver") if getattr(args, k) is not None]
    if not given:
        return
    kind = _model_kind(args.model)
    if kind not in (None, "equigraspflow"):
        raise ValueError(
            f"{', '.join(given)}: EquiGraspFlow's ODE sampler options; the {kind} model in "
            f"{args.model} samples with its own sampler (leave them out)"
        )


def _read_points(path: Path, key: str | None, surface_points: int) -> np.ndarray:
    from equigrasp.data.pointcloud import load_point_cloud

    allow_pickle = key is not None and path.suffix.lower() == ".npy"
    try:
        return load_point_cloud(
            path, key=key, allow_pickle=allow_pickle, surface_points=surface_points
        )
    except ValueError as exc:
        if "pickled object" in str(exc) and key is None and path.suffix.lower() == ".npy":
            raise ValueError(
                f"{exc}. On the command line, pass --key NAME (e.g. --key smoothed_object_pc) "
                "to read the entry NAME of a trusted pickled .npy"
            ) from exc
        raise


@contextlib.contextmanager
def _naming_cloud_errors(what: str) -> Iterator[None]:
    """Re-raise ``predict``'s cloud errors (``"points: ..."``) with ``what`` in front."""
    try:
        yield
    except ValueError as exc:
        msg = str(exc)
        if not msg.startswith("points: "):
            raise
        raise ValueError(f"{what}: {msg.removeprefix('points: ')}") from exc


def _run(args: argparse.Namespace) -> int:
    import torch

    from equigrasp.data.pointcloud import MESH_SURFACE_POINTS, is_mesh_file
    from equigrasp.inference import (
        COLLISION_MARGIN,
        DENSITY_FLOOR,
        FLOW_DEFAULTS,
        PALM_SPACINGS,
        GraspGenerator,
        training_card,
    )
    from equigrasp.pretrained import resolve_model

    _check_args(args)
    pts_path = Path(args.points)
    mesh = is_mesh_file(pts_path)
    count = MESH_SURFACE_POINTS  # unused for a cloud file
    if mesh:  # the model's own point count, from its card: the file is read before the weights
        n = args.points_count
        n = int(training_card(resolve_model(args.model))["points"]) if n is None else n
        count = n or MESH_SURFACE_POINTS
    raw = _read_points(pts_path, args.key, count)
    if args.threads:
        torch.set_num_threads(args.threads)
    dtype = torch.float64 if args.dtype == "float64" else torch.float32
    gen = GraspGenerator.from_pretrained(
        args.model, device=args.device or "cpu", dtype=dtype, num_points=args.points_count
    )
    margin = COLLISION_MARGIN if args.collision_margin is None else args.collision_margin
    floor = DENSITY_FLOOR if args.density_floor is None else args.density_floor or None
    if not args.filter_collisions:
        floor = None  # part of the collision filter (a floor given with it is refused)
    # predict's cloud checks ("points: ...") name the file, and say when it was a mesh's
    what = f"{pts_path} (a mesh, sampled on its surface)" if mesh else str(pts_path)
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught, _naming_cloud_errors(what):
        warnings.simplefilter("always")
        res = gen.predict(
            raw,
            args.num,
            seed=args.seed,
            guidance=args.guidance,
            steps=args.steps,
            solver=args.solver,
            filter_collisions=args.filter_collisions,
            collision_margin=margin,
            table_plane=_table_plane(args.table_plane),
            max_draws=args.max_draws,
            keep_invalid=args.keep_invalid,
            pregrasp_distance=args.pregrasp,
            density_floor=floor,
            allow_out_of_range=args.allow_out_of_range,
            rank=args.rank,
            min_score="auto" if args.min_score is None else (args.min_score or None),
            refine="auto" if args.refine is None else args.refine,
            palm_spacings=PALM_SPACINGS
            if args.palm_spacings is None
            else (args.palm_spacings or None),
        )
    dt = time.perf_counter() - t0
    for w in caught:
        print(f"equigrasp: warning: {w.message}", file=sys.stderr)
    pts = res.points
    filtered = args.filter_collisions or args.table_plane is not None
    source = f"{len(raw)} sampled on the mesh surface" if mesh else f"input {len(raw)}"
    print(
        f"{len(res)} grasps from {len(pts)} points ({source}) in {dt * 1e3:.0f} ms; "
        f"cloud centre {np.round(pts.mean(0), 4).tolist()} m"
        + (f"; {int(res.valid.sum())} pass the filters" if filtered else "")
        + (f" ({res.draws} draws)" if res.draws > 1 else "")
    )
    flow = {k: getattr(args, k) for k in FLOW_DEFAULTS}
    if gen.baseline is None:  # EquiGraspFlow: the ODE options used; a baseline has none
        flow = {k: FLOW_DEFAULTS[k] if v is None else v for k, v in flow.items()}
    meta = {
        "model": str(args.model),
        "model_type": gen.baseline or "equigraspflow",
        "points_file": str(pts_path),
        "input_points": len(raw),
        "input_mesh": mesh,
        **flow,
        "seed": args.seed,
        "pregrasp_offset": args.pregrasp,
        "filter_collisions": bool(args.filter_collisions),
        "collision_margin": margin if args.filter_collisions else None,
        "density_floor": floor,
        "rank": args.rank,
        "min_score": res.min_score,
        "refine": res.refine_steps,
        "palm_clearance": res.palm_clearance,
        "draws": res.draws,
        "frame": "input cloud, metres; hand frame: origin at the hand base, +z approach, x closing",
    }
    arrays = {
        "grasps": res.poses,
        "pregrasps": res.pregrasp,
        "tcp": res.tcp,
        "position": res.position,
        "quaternion_xyzw": res.quaternion,
        "width": res.width,
        "valid": res.valid,
    }
    if res.collision_points is not None:
        arrays["collision_points"] = res.collision_points
    if res.table_clearance is not None:
        arrays["table_clearance"] = res.table_clearance
    if res.density is not None:
        arrays["density"] = res.density
    if res.score is not None:
        arrays["score"] = res.score
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        if out.suffix.lower() == ".npz":
            np.savez(out, **arrays, points=pts, meta=json.dumps(meta))
        else:
            lists = {k: v.tolist() for k, v in arrays.items()}
            out.write_text(json.dumps({**meta, **lists}, indent=1))
        print(f"wrote {out}")
    if len(res) == 0 and (args.html or args.png):
        print("equigrasp: no grasp to draw: none passed the filters", file=sys.stderr)
        return 0
    from equigrasp.evaluate.viz import save_html, save_png

    title = f"{len(res)} grasps on {pts_path.name}"
    success = list(res.valid) if filtered else None
    if args.html:
        path = save_html(args.html, pts, res.poses, title, success, not args.html_cdn)
        print(f"wrote {path}")
    if args.png:
        print(f"wrote {save_png(args.png, pts, res.poses, title, success)}")
    return 0


def add_parser(subparsers: Any) -> None:
    """Register ``sample``."""
    p = subparsers.add_parser(
        "sample",
        help="generate grasps for a point cloud file",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--model",
        default=DEFAULT_MODEL_NAME,
        help="model folder (save_pretrained) or a shipped model: "
        + ", ".join(PRETRAINED + BASELINES)
        + f" (default {DEFAULT_MODEL_NAME})",
    )
    p.add_argument(
        "--points", required=True, help="point cloud file, or a mesh file to sample (metres)"
    )
    p.add_argument(
        "--key",
        default=None,
        help="array name in a .npz, or the entry of a pickled-dict .npy "
        "(e.g. smoothed_object_pc; enables unpickling: trusted files only)",
    )
    p.add_argument("--num", type=int, default=100, help="grasps to generate")
    p.add_argument("--out", default=None, help="grasps file (.npz or .json)")
    p.add_argument("--html", default=None, help="interactive 3-D view (plotly HTML)")
    p.add_argument(
        "--html-cdn",
        action="store_true",
        help="load plotly.js from its CDN (small HTML; needs internet to view)",
    )
    p.add_argument("--png", default=None, help="static picture (PNG)")
    p.add_argument(
        "--pregrasp",
        type=float,
        default=0.1,
        help="pre-grasp offset along the gripper's -z (metres)",
    )
    flow_only = "EquiGraspFlow only; a baseline refuses it"
    p.add_argument(
        "--guidance", type=float, default=None, help=f"guidance weight beta (2.0; {flow_only})"
    )
    p.add_argument("--steps", type=int, default=None, help=f"ODE steps (12; {flow_only})")
    p.add_argument(
        "--solver",
        default=None,
        choices=("rkmk4", "euler"),
        help=f"ODE solver (rkmk4; {flow_only})",
    )
    p.add_argument(
        "--points-count",
        type=int,
        default=None,
        help="points given to the model (default: its training count, 1024 for full clouds, "
        "512 for partial ones; 0 = the cloud's distinct points as they are, at most 4096)",
    )
    p.add_argument(
        "--filter-collisions",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="drop grasps whose open hand contains cloud points (default on; "
        "--no-filter-collisions: the model's own draw)",
    )
    p.add_argument(
        "--collision-margin",
        type=float,
        default=None,
        help="grow the hand's boxes by this much for the filter (metres; default 0.003)",
    )
    p.add_argument(
        "--max-draws",
        type=int,
        default=4,
        help="draws at most to fill --num through the filters (default 4)",
    )
    p.add_argument(
        "--density-floor",
        type=float,
        default=None,
        help="with the collision filter, also drop grasps whose density among all drawn "
        "grasps is below this share of their median: the isolated draws, which fail more "
        "often (default 0.22; 0: off)",
    )
    p.add_argument(
        "--rank",
        type=int,
        default=None,
        help="fill this many times --num through the filters (2-10) and keep the --num that "
        "the model's grasp evaluator scores most likely to hold (full and partial have one; "
        "on every test set 3 held more, at a wider spread)",
    )
    p.add_argument(
        "--min-score",
        type=float,
        default=None,
        help="also drop grasps that the model's grasp evaluator gives a success probability "
        "under this (0-1), drawing again; the best of them fill in if too few pass "
        "(default: the evaluator's own, 0.9 for full, with the filter and no --rank; 0: off)",
    )
    p.add_argument(
        "--palm-spacings",
        type=float,
        default=None,
        help="also drop grasps whose palm is nearer the cloud in front of it than this many "
        "(0-10) of the cloud's median point spacings (default 1: a sparse cloud shows thin "
        "edges only to within about its spacing, and a hand pushed deep onto one meets it "
        "with the palm; 0: off)",
    )
    p.add_argument(
        "--refine",
        type=int,
        default=None,
        help="move each grasp this many steps (0-20; 1 mm and 1 degree each) uphill on the "
        "model's grasp evaluator's score, keeping its best scored pose (default: 4 where the "
        "model has an evaluator, as full and partial do, with the filter and no --rank; 0: none)",
    )
    p.add_argument(
        "--keep-invalid",
        action="store_true",
        help="one draw, written whole, the grasps that fail a filter marked valid = false",
    )
    p.add_argument(
        "--table-plane",
        default=None,
        metavar="A,B,C,D",
        help="table plane A x + B y + C z + D = 0 (normal towards the object): drop grasps "
        "whose hand goes below it",
    )
    p.add_argument(
        "--allow-out-of-range",
        action="store_true",
        help="warn instead of refusing a cloud far outside the training clouds' size",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default=None, help="torch device: cpu (default), cuda, mps, auto")
    p.add_argument(
        "--dtype", default="float32", choices=("float32", "float64"), help="model precision"
    )
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.set_defaults(func=_run)
