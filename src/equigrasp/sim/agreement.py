"""Agreement of this simulator's labels with ACRONYM's (a figure, not a test).

Reads an ACRONYM h5 file (its ``grasps/transforms`` and
``grasps/qualities/flex/object_in_gripper``) and its mesh, convex-decomposes the mesh,
simulates every grasp (or a random subset) and prints the confusion matrix and agreement.

Usage::

    python -m equigrasp.sim.agreement [H5] [--mesh-root DIR] [--subset 300] [--no-gravity]
        [--force N] [--friction MU] [--shake S] [--shake-axes zyx] [--box-fingers]
        [--pad-half-width M] [--json OUT]

The defaults are :class:`SimConfig`'s labelling defaults (gravity on, ACRONYM's object
mass from the h5 file, Panda pad geometry); the flags override single levers.

Without ``H5`` it uses the real mug in ``../shared/fixtures/acronym`` (or
``$EQUIGRASP_FIXTURES/acronym``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import trimesh

from equigrasp.sim.mujoco_sim import GraspSimulator, SimConfig, as_sim_object

__all__ = ["acronym_agreement", "load_acronym_raw", "main"]


def _default_h5() -> Path | None:
    env = os.environ.get("EQUIGRASP_FIXTURES")
    root = Path(env) if env else Path(__file__).resolve().parents[3].parent / "shared" / "fixtures"
    files = sorted((root / "acronym" / "grasps").glob("*.h5"))
    return files[0] if files else None


def load_acronym_raw(
    h5_path: str | Path, mesh_root: str | Path | None = None
) -> tuple[trimesh.Trimesh, np.ndarray, np.ndarray, dict[str, Any]]:
    """ACRONYM file -> (scaled mesh, transforms (G, 4, 4), labels (G,) int, object info).

    ``mesh_root`` defaults to the folder above ``grasps/`` (ACRONYM's layout).
    """
    h5_path = Path(h5_path)
    root = Path(mesh_root) if mesh_root is not None else h5_path.parent.parent
    with h5py.File(h5_path, "r") as f:
        T = np.asarray(f["grasps/transforms"], dtype=np.float64)
        y = np.asarray(f["grasps/qualities/flex/object_in_gripper"]).astype(np.int64)
        mesh_file = f["object/file"][()]
        mesh_file = mesh_file.decode() if isinstance(mesh_file, bytes) else str(mesh_file)
        scale = float(f["object/scale"][()])
        info = {k: float(f[f"object/{k}"][()]) for k in ("mass", "friction") if f"object/{k}" in f}
    mesh = trimesh.load(root / mesh_file, force="mesh")
    mesh.apply_scale(scale)
    return mesh, T, y, info


def acronym_agreement(
    h5_path: str | Path,
    mesh_root: str | Path | None = None,
    config: SimConfig | None = None,
    subset: int | None = None,
    seed: int = 0,
    use_acronym_mass: bool = True,
) -> dict[str, Any]:
    """Simulate an ACRONYM file's grasps and compare with its labels.

    Returns:
        dict with ``confusion`` [[TN, FP], [FN, TP]] (rows: ACRONYM 0/1, columns: ours 0/1),
        ``agreement``, ``n``, our ``reasons`` counts, timings and the config used.
    """
    mesh, T, y, info = load_acronym_raw(h5_path, mesh_root)
    cfg = config or SimConfig()
    if use_acronym_mass and "mass" in info and cfg.object_mass is None:
        cfg = dataclasses.replace(cfg, object_mass=info["mass"])
    idx = np.arange(len(T))
    if subset is not None and subset < len(T):
        idx = np.sort(np.random.default_rng(seed).choice(len(T), subset, replace=False))
    t0 = time.perf_counter()
    obj = as_sim_object(mesh, cfg.decomposition)
    t1 = time.perf_counter()
    sim = GraspSimulator(obj, cfg)
    res = sim.evaluate(T[idx])
    t2 = time.perf_counter()
    ours = res.success.astype(np.int64)
    ref = y[idx]
    conf = np.zeros((2, 2), dtype=np.int64)
    for a, b in zip(ref, ours, strict=True):
        conf[a, b] += 1
    return {
        "file": str(h5_path),
        "n": len(idx),
        "acronym_success": int(ref.sum()),
        "ours_success": int(ours.sum()),
        "confusion": conf.tolist(),
        "agreement": float((ref == ours).mean()),
        "reasons": res.counts(),
        "parts": len(obj.parts),
        "decompose_s": t1 - t0,
        "simulate_s": t2 - t1,
        "grasps_per_s": len(idx) / (t2 - t1),
        "config": dataclasses.asdict(cfg),
    }


def main(argv: list[str] | None = None) -> int:
    """CLI entry point; prints a report and returns an exit code."""
    ap = argparse.ArgumentParser(prog="python -m equigrasp.sim.agreement", description=__doc__)
    ap.add_argument("h5", nargs="?", help="ACRONYM h5 file (default: the fixture mug)")
    ap.add_argument("--mesh-root", default=None)
    ap.add_argument("--subset", type=int, default=None, help="simulate a random subset")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-gravity", action="store_true", help="zero gravity (SE(3)-invariant)")
    ap.add_argument(
        "--box-fingers",
        action="store_true",
        help="whole-finger box contacts instead of the Panda pads",
    )
    ap.add_argument("--pad-half-width", type=float, default=None, help="pad half width (m)")
    ap.add_argument("--shake-axes", default=None, help="e.g. 'zyx'; '' for the single axis")
    ap.add_argument("--force", type=float, default=None, help="finger force (N)")
    ap.add_argument("--friction", type=float, default=None, help="sliding friction")
    ap.add_argument("--shake", type=float, default=None, help="scale both shake amplitudes")
    ap.add_argument("--json", default=None, help="also write the report here")
    args = ap.parse_args(argv)
    h5 = Path(args.h5) if args.h5 else _default_h5()
    if h5 is None:
        print("no ACRONYM file given and no fixtures found", file=sys.stderr)
        return 2
    cfg = SimConfig()
    if args.no_gravity:
        cfg = dataclasses.replace(cfg, gravity=False)
    if args.box_fingers:
        cfg = dataclasses.replace(cfg, pad_geometry=False)
    if args.pad_half_width is not None:
        cfg = dataclasses.replace(cfg, pad_half_width=args.pad_half_width)
    if args.shake_axes is not None:
        cfg = dataclasses.replace(cfg, shake_axes=args.shake_axes)
    if args.force is not None:
        cfg = dataclasses.replace(cfg, finger_force=args.force)
    if args.friction is not None:
        cfg = dataclasses.replace(cfg, friction=(args.friction, *cfg.friction[1:]))
    if args.shake is not None:
        cfg = dataclasses.replace(
            cfg,
            shake_translation=cfg.shake_translation * args.shake,
            shake_rotation=cfg.shake_rotation * args.shake,
        )
    rep = acronym_agreement(h5, args.mesh_root, cfg, args.subset, args.seed)
    (tn, fp), (fn, tp) = rep["confusion"]
    print(f"{rep['file']}: {rep['n']} grasps, {rep['parts']} convex parts")
    print("                 ours=fail  ours=success")
    print(f"ACRONYM=fail     {tn:9d}  {fp:12d}")
    print(f"ACRONYM=success  {fn:9d}  {tp:12d}")
    print(f"agreement {100 * rep['agreement']:.1f}%  our reasons {rep['reasons']}")
    print(
        f"simulated at {rep['grasps_per_s']:.1f} grasps/s "
        f"(decomposition {rep['decompose_s']:.2f} s)"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(rep, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
