"""``equigrasp sample``: grasps for a point cloud from a trained model, with pictures.

Example::

    equigrasp sample --model runs/full_so3/best --points mug.ply --num 100 \\
        --out grasps.npz --html view.html --png view.png

The cloud (``.ply``, ``.pcd``, ``.xyz``/``.txt``, ``.npy``, ``.npz``; metres) is
voxel-downsampled to ``--points-count`` points (1024, the paper's full-cloud size) and the
grasps are returned in the cloud's own frame (the model centres internally). A ``.npy``
holding a pickled dict (e.g. a RealSense capture) is only read with ``--key NAME``, which is
the explicit opt-in to unpickling: pass it only for files you trust.

Outputs: ``.npz`` with ``grasps (n, 4, 4)``, ``pregrasps (n, 4, 4)`` (the grasp moved back by
``--pregrasp`` metres along its own -z, the approach axis), ``points`` (the cloud given to
the model); or ``.json`` with the same as nested lists.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from equigrasp.pretrained import PRETRAINED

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
    """``num`` grasps ``(num, 4, 4)`` float64 for ``points (N, 3)`` (metres, input frame)."""
    import torch

    ref = next(model.parameters())
    g = torch.Generator(device=ref.device)
    g.manual_seed(int(seed))
    pts = torch.as_tensor(points, dtype=ref.dtype, device=ref.device)
    out = model.sample(pts, int(num), steps=steps, guidance=guidance, solver=solver, generator=g)
    return out.double().cpu().numpy()


def _run(args: argparse.Namespace) -> int:
    import torch

    from equigrasp.core.model import EquiGraspFlow
    from equigrasp.data.pointcloud import load_point_cloud, voxel_downsample
    from equigrasp.pretrained import resolve_model

    if args.num < 1:
        raise ValueError(f"--num must be positive, got {args.num}")
    if args.pregrasp < 0:
        raise ValueError(f"--pregrasp must be >= 0 metres, got {args.pregrasp}")
    if args.out and Path(args.out).suffix.lower() not in (".npz", ".json"):
        raise ValueError(f"--out must end in .npz or .json, got {args.out}")
    dtype = torch.float64 if args.dtype == "float64" else torch.float32
    model_dir = resolve_model(args.model)
    model = EquiGraspFlow.from_pretrained(model_dir, device=args.device, dtype=dtype)
    model.eval()
    if args.threads:
        torch.set_num_threads(args.threads)
    pts_path = Path(args.points)
    allow_pickle = args.key is not None and pts_path.suffix.lower() == ".npy"
    try:
        raw = load_point_cloud(pts_path, key=args.key, allow_pickle=allow_pickle)
    except ValueError as exc:
        if "pickle" in str(exc) and args.key is None:
            raise ValueError(
                f"{exc}. On the command line, pass --key NAME (e.g. --key smoothed_object_pc) "
                "to read the entry NAME of a trusted pickled .npy"
            ) from exc
        raise
    n_in = len(raw)
    pts = raw
    if args.points_count and n_in != args.points_count:
        pts = voxel_downsample(raw, args.points_count, rng=args.seed)
    t0 = time.perf_counter()
    grasps = sample_grasps(model, pts, args.num, args.guidance, args.steps, args.solver, args.seed)
    dt = time.perf_counter() - t0
    pre = pregrasp_poses(grasps, args.pregrasp)
    print(
        f"{args.num} grasps from {len(pts)} points (input {n_in}) in {dt * 1e3:.0f} ms; "
        f"cloud centre {np.round(pts.mean(0), 4).tolist()} m"
    )
    meta = {
        "model": str(args.model),
        "points_file": str(pts_path),
        "input_points": n_in,
        "guidance": args.guidance,
        "steps": args.steps,
        "solver": args.solver,
        "seed": args.seed,
        "pregrasp_offset": args.pregrasp,
        "frame": "input cloud, metres",
    }
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        if out.suffix.lower() == ".npz":
            np.savez(out, grasps=grasps, pregrasps=pre, points=pts, meta=json.dumps(meta))
        else:
            out.write_text(
                json.dumps({**meta, "grasps": grasps.tolist(), "pregrasps": pre.tolist()}, indent=1)
            )
        print(f"wrote {out}")
    from equigrasp.evaluate.viz import save_html, save_png

    title = f"{args.num} grasps on {pts_path.name}"
    if args.html:
        print(f"wrote {save_html(args.html, pts, grasps, title, self_contained=not args.html_cdn)}")
    if args.png:
        print(f"wrote {save_png(args.png, pts, grasps, title)}")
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
        required=True,
        help="model folder (save_pretrained) or a shipped model: " + ", ".join(PRETRAINED),
    )
    p.add_argument("--points", required=True, help="point cloud file (metres)")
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
    p.add_argument("--guidance", type=float, default=2.0, help="guidance weight beta")
    p.add_argument("--steps", type=int, default=20, help="ODE steps")
    p.add_argument("--solver", default="rkmk4", choices=("rkmk4", "euler"))
    p.add_argument(
        "--points-count",
        type=int,
        default=1024,
        help="voxel-downsample to this many points (0 = use the cloud as is)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default=None, help="torch device (default cpu)")
    p.add_argument(
        "--dtype", default="float32", choices=("float32", "float64"), help="model precision"
    )
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.set_defaults(func=_run)
