"""Why grasps fail, per category: failure reasons, distance to the labels, label tolerance.

Usage: ``python experiments/diagnose_grasps.py [MODEL] [--root v1] [--split val]
[--objects 3] [--categories laptop,mug,bowl,pencil] [--names A,B] [--png DIR] [--tolerance]``

``--root`` is a ``data.root`` (``v1``, ``v4``, ``real`` or a folder; the real set has only a
``test`` split); ``--names`` picks objects by name instead of the first ``--objects``;
``--png DIR`` draws each object's cloud with its grasps (green: held, red: failed).
``--partial`` gives the model 512 points of the surface seen from ``--view`` (a direction
in the object's frame, default ``1,-1,1``: from above at 35 degrees), as for the partial
model; the pictures then also show the unseen surface in light blue.

For the first ``--objects`` objects of each category of ``--split`` (canonical pose, one
surface sampling), 100 grasps from ``MODEL`` (guidance 2, 20 RKMK4 steps) are simulated and
compared with the object's labelled successes:

- ``success`` and the simulator's failure reasons (``empty`` = closed on nothing);
- ``far``: the share of grasps whose hand origin is more than 15 mm from every labelled
  grasp, and ``d50``: the median distance to the nearest one (mm). The same two numbers for
  100 *held-out labelled* grasps against the other labels give the scale the labels allow.

``--tolerance`` also re-simulates 50 labelled successes per object with Gaussian noise on
the position (5/10/20 mm per axis) or the orientation (5/10 degrees per axis): how precise a
grasp must be on each category. ``--fine`` does the same at 80 labels per object for
small changes: none (the labels' own reproducibility), a shift of exactly 1 mm along the
closing axis (+-x of the hand, which a symmetric gripper closing on a floating object
should not care about), 1 and 2 mm Gaussian noise per axis, and 1 and 2 degrees per axis.
A category whose labels lose many points under 1 mm is limited by how chaotic the
simulated outcome is there, not by the model. Comparing ``--split train`` with ``--split val`` tells
under-fitting (both bad) from over-fitting (train good, val bad).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from equigrasp.core.model import EquiGraspFlow
from equigrasp.data.pointcloud import sample_partial, sample_surface
from equigrasp.data.sources import load_records
from equigrasp.evaluate.viz import save_png
from equigrasp.pretrained import resolve_model
from equigrasp.sim.mujoco_sim import SimConfig, as_sim_object, evaluate_grasps

FAR = 0.015  # metres


def _near(query: np.ndarray, labels: np.ndarray) -> tuple[float, float]:
    """(share farther than FAR, median nearest distance in mm) of ``query (n, 4, 4)``."""
    d = np.linalg.norm(query[:, None, :3, 3] - labels[None, :, :3, 3], axis=-1).min(1)
    return 100.0 * float(np.mean(d > FAR)), 1000.0 * float(np.median(d))


def _perturbed(
    grasps: np.ndarray,
    dx: float,
    drot_deg: float,
    rng: np.random.Generator,
    closing_shift: float = 0.0,
) -> np.ndarray:
    """Labelled grasps ``(n, 4, 4)`` with Gaussian position noise ``dx`` (m per axis),
    rotation noise ``drot_deg`` (degrees per axis) and a shift of exactly
    ``closing_shift`` (m, random sign) along each grasp's closing axis (its x column)."""
    out = grasps.copy()
    out[:, :3, 3] += dx * rng.standard_normal((len(out), 3))
    if closing_shift:
        sign = rng.choice([-1.0, 1.0], size=(len(out), 1))
        out[:, :3, 3] += closing_shift * sign * out[:, :3, 0]
    if drot_deg:
        rv = np.radians(drot_deg) * rng.standard_normal((len(out), 3))
        out[:, :3, :3] = out[:, :3, :3] @ Rotation.from_rotvec(rv).as_matrix()
    return out


def _sim_object(record: object) -> object:
    """The simulator's object of a record: its convex parts, or its mesh (real objects)."""
    parts = record.meta.get("parts")
    return as_sim_object(list(parts) if parts is not None else record.mesh)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", nargs="?", default="full")
    ap.add_argument("--split", default="val", choices=("train", "val", "test"))
    ap.add_argument("--objects", type=int, default=3)
    ap.add_argument("--categories", default="laptop,mug,bowl,pencil")
    ap.add_argument("--tolerance", action="store_true")
    ap.add_argument("--fine", action="store_true", help="1-2 mm / 1-2 degree tolerance")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--root", default=None, help="data.root: v1 (default), v4, real, a folder")
    ap.add_argument("--names", default=None, help="comma-separated object names")
    ap.add_argument("--png", default=None, help="folder for one picture per object")
    ap.add_argument("--partial", action="store_true", help="512 points seen from --view")
    ap.add_argument("--view", default="1,-1,1", help="view direction x,y,z (object frame)")
    args = ap.parse_args()
    view = np.array([float(v) for v in args.view.split(",")])
    if view.shape != (3,) or not np.linalg.norm(view) > 0:
        raise SystemExit(f"--view must be three numbers x,y,z, not all zero; got {args.view!r}")
    torch.set_num_threads(args.threads)
    model = EquiGraspFlow.from_pretrained(resolve_model(args.model)).eval()
    data = {"source": "benchmark", "root": args.root}
    records = load_records(data, [args.split])[args.split]
    names = args.names.split(",") if args.names else None
    rng = np.random.default_rng(0)
    for cat in args.categories.split(","):
        if names is not None:
            recs = [r for r in records if r.category == cat and r.name in names]
            if not recs:
                continue
        else:
            recs = [r for r in records if r.category == cat][: args.objects]
        if not recs:
            raise SystemExit(f"no {cat!r} objects in the {args.split} split")
        for r in recs:
            obj = _sim_object(r)
            full = np.asarray(sample_surface(r.mesh, 1024, 0), dtype=np.float32)
            pts = full
            if args.partial:
                seen = sample_partial(r.mesh, view / np.linalg.norm(view), 512, 0)
                pts = np.asarray(seen, dtype=np.float32)
            with torch.no_grad():
                gen = model.sample(
                    torch.from_numpy(pts), 100, generator=torch.Generator().manual_seed(0)
                )
            gen = gen.double().numpy()
            res = evaluate_grasps(obj, gen, SimConfig())
            labels = np.asarray(r.grasps)
            order = rng.permutation(len(labels))
            held, rest = labels[order[:100]], labels[order[100:]]
            fails = {k: v for k, v in res.counts().items() if k != "success" and v}
            (gf, gd), (hf, hd) = _near(gen, rest), _near(held, rest)
            print(
                f"{r.name}: success {100 * res.success.mean():.0f}% {fails}; generated far "
                f"{gf:.0f}% d50 {gd:.0f} mm; held-out labels far {hf:.0f}% d50 {hd:.0f} mm",
                flush=True,
            )
            if args.png:
                title = f"{r.name}: {100 * res.success.mean():.0f}% held; failed {fails}"
                hidden = full if args.partial else None
                out = Path(args.png) / f"{r.name}.png"
                save_png(out, pts, gen, title, res.success, hidden=hidden)
        if args.tolerance:
            cells = []
            for dx, dr in ((0.005, 0), (0.01, 0), (0.02, 0), (0, 5), (0, 10)):
                succ = []
                for r in recs:
                    labels = np.asarray(r.grasps)
                    pick = labels[rng.choice(len(labels), 50, replace=False)]
                    obj = _sim_object(r)
                    grasps = _perturbed(pick, dx, dr, rng)
                    succ.append(evaluate_grasps(obj, grasps, SimConfig()).success.mean())
                cells.append(f"{1000 * dx:.0f} mm/{dr} deg: {100 * np.mean(succ):.0f}%")
            print(f"{cat} labelled successes under noise: " + ", ".join(cells), flush=True)
        if args.fine:
            cells = []
            for name, dx, dr, cs in (
                ("exact", 0.0, 0, 0.0),
                ("closing axis 1 mm", 0.0, 0, 0.001),
                ("1 mm", 0.001, 0, 0.0),
                ("2 mm", 0.002, 0, 0.0),
                ("1 deg", 0.0, 1, 0.0),
                ("2 deg", 0.0, 2, 0.0),
            ):
                succ = []
                for r in recs:
                    labels = np.asarray(r.grasps)
                    pick = labels[rng.choice(len(labels), 80, replace=False)]
                    obj = _sim_object(r)
                    grasps = _perturbed(pick, dx, dr, rng, closing_shift=cs)
                    succ.append(evaluate_grasps(obj, grasps, SimConfig()).success.mean())
                cells.append(f"{name}: {100 * np.mean(succ):.0f}%")
            print(f"{cat} labelled successes, small changes: " + ", ".join(cells), flush=True)


if __name__ == "__main__":
    main()
